"""Shared fixtures for the plant tests.

Simulations are kept short and computed once per module (module-scoped fixtures in the test files); the
numba kernels compile on first use (~40 s) and are cached on disk afterwards.
"""

from __future__ import annotations

import dataclasses
import math
import os

import pytest

from vehicle.params import ParameterError, PlantParams, load_preset

PRESET = "saab-93-ehb"


@pytest.fixture(scope="session", autouse=True)
def _sb3_logs_in_the_session_tmp(tmp_path_factory):
    """A bare SB3 model.learn() logs into SB3_LOGDIR, else into a new SB3-<date> folder of the temp dir."""
    os.environ.setdefault("SB3_LOGDIR", str(tmp_path_factory.mktemp("sb3_logs")))


@pytest.fixture(scope="session")
def preset() -> PlantParams:
    """The shipped thesis car, as loaded from its TOML preset."""
    return load_preset(PRESET)


def check_range_bounds(p: PlantParams, sections: dict[str, type]) -> int:
    """Just outside each field's range is refused naming the field; the bounds themselves are accepted
    (unless a cross-field check refuses them). Returns how many fields were checked."""
    checked = 0
    for sec, cls in sections.items():
        for f in dataclasses.fields(cls):
            if "range" not in f.metadata:
                continue
            lo, hi = f.metadata["range"]
            path = f"{sec}.{f.name}"
            for bad in (lo - max(abs(lo), 1.0) * 1e-3, hi + max(abs(hi), 1.0) * 1e-3):
                with pytest.raises(ParameterError) as e:
                    p.replace(**{path: bad})
                assert path in str(e.value), str(e.value)
            for ok in (lo, hi):
                try:
                    q = p.replace(**{path: ok})
                except ParameterError as e:  # only a cross-field check may refuse a bound value
                    assert "must be" in str(e) or "below" in str(e) or "at least one" in str(e), (path, ok, str(e))
                else:
                    assert math.isclose(getattr(getattr(q, sec), f.name), ok)
            checked += 1
    return checked
