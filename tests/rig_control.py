"""The brake rig's effect-free control (issue: at least 20 effect-free seeds, no finding in at least 19): the
EHB campaign without a hidden effect, torque wheels and disc temperatures logged, seeds the pipeline never
sees. Shared by the two targets' control tests (one file each, so that pytest-xdist runs them side by side)."""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from identify_thesis_synth import RIG_DRIVES, RIG_LAPS, make_lap_drives  # noqa: E402

from vehicle.identify import calibrate_many  # noqa: E402
from vehicle.params import load_preset  # noqa: E402

CONTROL_SEEDS = tuple(range(200, 220))


def control_results(target: str) -> list[dict]:
    """calibrate_many of the 20 effect-free rig sets on `target`, as JSON objects in seed order."""
    sets = [make_lap_drives(s, n_drives=RIG_DRIVES, laps=RIG_LAPS, disc_temperatures=True)[0] for s in CONTROL_SEEDS]
    return [r.as_json() for r in calibrate_many(load_preset("saab-93-ehb"), sets, target=target)]


def false_alarms(results: list[dict]) -> list[tuple[int, list]]:
    return [(s, [(f["effect"], f["p_value"]) for f in j["findings"]])
            for s, j in zip(CONTROL_SEEDS, results, strict=True) if j["findings"]]
