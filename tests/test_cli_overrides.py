"""--preset PATH.toml and repeatable --set KEY=VALUE, shared by simulate, replay, evaluate and calibrate."""

from __future__ import annotations

import argparse

import pytest

from regen.cli import build_parser, main
from vehicle.identify.cli import parse_sets, preset_from_args
from vehicle.params import load_preset


def test_parse_sets_values():
    assert parse_sets(["chassis.mass_kg=1450", "front_disc.model=\"lumped\"", "x.y=abc"]) == {
        "chassis.mass_kg": 1450, "front_disc.model": "lumped", "x.y": "abc"}
    with pytest.raises(ValueError, match="expected KEY=VALUE with a dotted key"):
        parse_sets(["mass=3"])


@pytest.mark.parametrize("command", ["simulate", "replay", "evaluate", "calibrate"])
def test_every_command_takes_preset_and_set(command):
    extra = ["--log", "x"] if command in ("replay", "calibrate") else []
    a = build_parser().parse_args([command, "--preset", "bev-compact", "--set", "chassis.mass_kg=1500",
                                   "--set", "sim.ambient_temperature_c=5"] + extra)
    p = preset_from_args(a)
    assert p.chassis.mass_kg == 1500.0 and p.sim.ambient_temperature_c == 5.0


def test_preset_from_a_toml_path(tmp_path):
    from importlib import resources

    text = resources.files("vehicle.presets").joinpath("bev-compact.toml").read_text(encoding="utf-8")
    path = tmp_path / "mine.toml"
    path.write_text(text.replace("mass_kg = 1360.0", "mass_kg = 1411.0"), encoding="utf-8")
    a = argparse.Namespace(preset=str(path), set_values=["propulsion.auxiliary_power_w=650"])
    p = preset_from_args(a)
    assert p.chassis.mass_kg == 1411.0 and p.propulsion.auxiliary_power_w == 650.0
    assert load_preset("bev-compact").chassis.mass_kg == 1360.0


@pytest.mark.parametrize("sets, message", [
    (["chassis.mass_kg=-5"], "chassis.mass_kg = -5: expected a finite number in [300.0, 5000.0]"),
    (["chassis.no_such=1"], "unknown field"),
    (["warp.speed=1"], "expected 'section.field' with section in"),
    (["chassis.mass_kg"], "expected KEY=VALUE"),
])
def test_bad_set_is_one_line_and_exit_2(capsys, sets, message):
    argv = ["simulate", "--quiet", "--duration", "0.1"]
    for s in sets:
        argv += ["--set", s]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0]
