"""The thesis's central finding (6.3-6.4.3), reproduced by the calibration pipeline and by the estimator rows.

Brake-rig logs come from the plant with the thesis's friction curves (tests/identify_thesis_synth.py: the
6.3.3.3 lap from cold, EHB braking asked by the thesis software with constant friction, sensor noise; a seed the
code under test never sees). The pipeline gets the preset with constant EHB pad friction and must name the
friction-temperature dependence and cut the held-out torque error as the thesis did (8-15 % -> below 8 %); in
the OEM case (OEM braking alone, front torque wheels) it gets the front OEM table flat and must name the OEM
pads' fade.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from identify_checks import injected_fit  # noqa: E402
from identify_thesis_synth import (  # noqa: E402
    DISC_EFFECTS,
    OEM_EFFECTS,
    RIG_EFFECTS,
    constant_friction,
    constant_oem_friction,
    disc_effect_of_seed,
    make_disc_drives,
    make_lap_drives,
    make_oem_drives,
    make_rig_drives,
    rig_effect_of_seed,
)

from vehicle import validation as V  # noqa: E402
from vehicle.identify import calibrate, calibrate_many  # noqa: E402
from vehicle.identify.library import library_names  # noqa: E402
from vehicle.params import load_preset  # noqa: E402

SEED = 7


@pytest.fixture(scope="module")
def thesis_car():
    return load_preset("saab-93-ehb")


def test_calibrate_names_the_friction_temperature_dependence(thesis_car):
    logs, truth = make_lap_drives(SEED)
    j = calibrate(constant_friction(thesis_car), logs).as_json()
    assert j["findings"], j["candidates"]
    top = j["findings"][0]
    assert top["effect"] == truth["effect"], (top["effect"], j["candidates"])
    before, after = j["baseline"]["median_held_out_error"], j["final"]["median_held_out_error"]
    assert before >= 4.0, before  # constant friction is measurably off (docs/calibration.md: about 5 % here, the
    # thesis's 8-15 % is for single braking instances, this is the RMS over every braking sample of a drive)
    assert after < 8.0, after  # thesis 6.4.3: 'constantly below 8 %' with mu(T) and the heat model
    assert after <= 0.6 * before, (before, after)  # the held-out error falls by at least 40 %
    assert not j["unexplained"], j["unexplained"]  # nothing left that the friction curve does not explain
    assert len(j["findings"]) == 1, [f["effect"] for f in j["findings"]]  # no second, spurious effect
    par = {q["name"]: q for q in top["parameters"]}
    curv, peak = par["ehb.pad_mu_curvature_per_k2"], par["ehb.pad_mu_peak"]
    assert curv["ci"][0] > 0.0  # the temperature dependence is there: zero lies outside its interval
    # the plant's parabola (thesis 6.3.1 preset): curvature 1.2e-6 per K^2 within 10 %, peak 0.35 within 0.005
    assert abs(curv["value"] - truth["value"]) <= 0.1 * truth["value"], (curv, truth)
    assert abs(peak["value"] - float(thesis_car.ehb.pad_mu_peak)) <= 0.005, peak


def test_the_estimator_friction_is_measured_by_the_thesis_procedure(thesis_car):
    curves = V.measured_friction(thesis_car)
    mu_t = V.estimator_belief(thesis_car, False, curves)
    const = V.estimator_belief(thesis_car, True, curves)
    # the EHB parabola the procedure reads lies near the plant's (peak 0.35 at 250 degC) but is not a copy of it
    assert abs(float(mu_t.ehb.pad_mu_peak) - float(thesis_car.ehb.pad_mu_peak)) < 0.03
    assert float(mu_t.ehb.pad_mu_peak) != float(thesis_car.ehb.pad_mu_peak)
    assert 150.0 < float(mu_t.ehb.pad_mu_peak_temperature_c) < 350.0
    # constant: the average of the measured curve, 'the average of friction curves' (6.4.3)
    assert float(const.ehb.pad_mu_peak) == pytest.approx(float(np.mean(curves["ehb"][1])))
    assert float(const.ehb.pad_mu_curvature_per_k2) == 0.0
    # the OEM curve falls continuously with temperature (6.3.2) as measured, too
    assert np.all(np.diff(curves["oem"][1]) < 0.0)


def test_torque_wheel_replay_scores_braking_and_replays_the_pedals(thesis_car):
    from vehicle.identify.replay import prepare_drives
    from vehicle.logs import MeasuredLog

    t = np.arange(0.0, 20.0, 0.01)
    drive = (t >= 2.0) & (t < 8.0)
    brake = (t >= 10.0) & (t < 16.0)
    tw = np.where(drive, 400.0, 0.0) - np.where(brake, 300.0, 0.0)  # braking reads negative at the hub
    sig = {"speed_mps": np.full_like(t, 20.0), "torque_wheel_rl_nm": tw,
           "brake_pedal_travel_m": np.where(brake, 0.03, 0.0), "throttle": np.where(drive, 0.4, 0.0)}
    d = prepare_drives(thesis_car, [MeasuredLog(name="rig", time_s=t, signals=sig)], "torque_wheel")[0]
    at = d.t_s[1:]
    assert np.all(d.counted[(at > 10.5) & (at < 15.5)]) and not np.any(d.counted[at < 9.0])
    assert d.scenario.mode == "replay" and d.scenario.dt_s == pytest.approx(0.01)
    assert np.max(d.scenario.pedal_travel_m) == pytest.approx(0.03)
    sig.pop("throttle")  # without both pedals the driver model follows the measured speed
    d = prepare_drives(thesis_car, [MeasuredLog(name="rig", time_s=t, signals=sig)], "torque_wheel")[0]
    assert d.scenario.mode == "follow"


def test_calibrate_names_the_oem_friction_fade(thesis_car):
    """The OEM half of 6.4.3: the driver brakes with the OEM brakes alone over 4-6 laps from cold (front torque
    wheels); the pipeline gets the preset with the front OEM pads' falling mu(T) table (6.3.2) flattened to its
    mean and must name the OEM friction fade, fit a curve that follows the plant's where the drives were, and cut
    the held-out error to within reach of what the plant's own replay gives (its floor: noise, quantisation)."""
    logs, truth = make_lap_drives(SEED, laps=(4, 6), system="oem")
    nominal = constant_oem_friction(thesis_car)
    j = calibrate(nominal, logs).as_json()
    assert j["findings"], j["candidates"]
    top = j["findings"][0]
    assert top["effect"] == truth["effect"] == "oem_pad_friction_vs_temperature", (top["effect"], j["candidates"])
    assert len(j["findings"]) == 1, [f["effect"] for f in j["findings"]]
    before, after = j["baseline"]["median_held_out_error"], j["final"]["median_held_out_error"]
    true_model = calibrate(thesis_car, logs).as_json()  # the plant's own preset: nothing to find, only the floor
    assert not true_model["findings"], [f["effect"] for f in true_model["findings"]]
    floor = true_model["baseline"]["median_held_out_error"]
    assert before >= floor + 0.5, (before, floor)  # the flat table is measurably off (2.3 % against 1.6 %)
    assert after <= 0.75 * before and after <= floor + 0.25, (before, after, floor)
    par = {q["name"]: q for q in top["parameters"]}
    fade, scale = par["oem_brake.pad_mu_fade_per_k2"], par["oem_brake.pad_mu_scale_ratio"]
    assert fade["ci"][0] > 0.0  # the friction falls with temperature: zero lies outside the interval
    # the fitted curve against the plant's table where the laps braked (5-95 % of the braking samples' friction
    # temperature: 50-225 degC): within 0.004, 1 % of mu
    t_tab, mu_tab = np.asarray(thesis_car.oem_brake.front_pad_mu_vs_temperature, dtype=float).T
    mu0 = float(np.asarray(nominal.oem_brake.front_pad_mu_vs_temperature)[0, 1])
    temps = np.linspace(50.0, 225.0, 15)
    fitted = mu0 * scale["value"] * (1.0 - fade["value"] * (temps - 20.0) ** 2)
    np.testing.assert_allclose(fitted, np.interp(temps, t_tab, mu_tab), atol=0.004)
    assert 0.3 * truth["value"] < fade["value"] < 1.5 * truth["value"], (fade, truth)


# ------------------------------------------------------------------------------------------ hidden rig effects
# parameter tolerance (absolute), stated here and in docs/calibration.md
RIG_TOLERANCE = {"ehb.dead_time_s": 0.01, "ehb.apply_time_constant_s": 0.01, "ehb.release_time_constant_s": 0.01,
                 "ehb.pad_mu_peak": 0.005, "ehb.pad_mu_curvature_per_k2": 0.15e-6, "torque_gain": 0.015,
                 "torque_offset_nm": 10.0, "torque_delay_s": 0.02, "ehb.pad_mu_per_pa": 0.008e-6,
                 "ehb.pad_mu_per_sliding_mps": 0.0015, "oem_brake.pad_mu_per_pa": 0.008e-6,
                 "oem_brake.pad_mu_per_sliding_mps": 0.0015, "oem_brake.friction_pad_temperature_weight": 0.05}


@pytest.fixture(scope="module")
def rig(thesis_car):
    """Seeds 0..len(RIG_EFFECTS)-1 (every RIG_EFFECTS entry once) and the OEM campaign's OEM_EFFECTS (seeds 20, 21)
    with an effect-free OEM set (seed 22): one batched screening run (the EHB campaign's effect-free control:
    tests/test_identify_rig_control.py)."""
    made = [make_rig_drives(s, rig_effect_of_seed(s)) for s in range(len(RIG_EFFECTS))]
    made += [make_oem_drives(20 + k, e) for k, e in enumerate((*OEM_EFFECTS, None))]
    res = calibrate_many(thesis_car, [m[0] for m in made])
    return [(truth, r.as_json()) for (_, truth), r in zip(made, res, strict=True)]


def test_rig_generator_covers_the_brake_library(thesis_car):
    """Every brake-library effect is hidden somewhere: RIG_EFFECTS here, the OEM pads' pressure and speed terms in
    the OEM campaign (OEM_EFFECTS, here too), the OEM fade in its own (test_calibrate_names_the_oem_friction_fade),
    the heat model's on the disc temperatures (DISC_EFFECTS), which show them (docs/calibration.md)."""
    drawn = {rig_effect_of_seed(s) for s in range(len(RIG_EFFECTS))}
    assert drawn == set(RIG_EFFECTS)
    rest = set(library_names(thesis_car, "torque_wheel")) - drawn - set(OEM_EFFECTS)
    assert rest == {"oem_pad_friction_vs_temperature", "convection_scale", "disc_heat_capacity"}
    assert rest - {"oem_pad_friction_vs_temperature"} <= set(DISC_EFFECTS)


@pytest.mark.parametrize("seed", range(len(RIG_EFFECTS) + len(OEM_EFFECTS)))
def test_hidden_rig_effect_named_fitted_and_cut(rig, seed):
    truth, j = rig[seed]
    params = injected_fit(truth, j, seed)
    fitted = {q["name"]: q["value"] for q in params}
    for name, value in truth["values"].items():
        assert abs(fitted[name] - value) <= RIG_TOLERANCE[name], (seed, name, fitted[name], value)


def test_effect_free_oem_campaign_gives_no_finding(rig):
    truth, j = rig[-1]
    assert truth["effect"] is None and not j["findings"], j["findings"]


# ------------------------------------------------------------------------------------------ disc temperatures
# tolerances on the fitted values: the effect-free replay itself is 0.5-0.9 % off the logs (noise, 0.5 K steps,
# the 0.5 s record grid), which the fit can lean on
DISC_TOLERANCE = {"convection_scale": 0.1, "heat_capacity_scale": 0.05, "temperature_gain": 0.03,
                  "temperature_offset_k": 1.5}  # relative for the scales, absolute for the sensor


@pytest.fixture(scope="module")
def disc(thesis_car):
    """Seeds 0..2 (every DISC_EFFECTS entry once) and one effect-free seed on the disc_temperature target."""
    made = [make_disc_drives(s, disc_effect_of_seed(s)) for s in range(len(DISC_EFFECTS))]
    made.append(make_disc_drives(100, None))
    res = calibrate_many(thesis_car, [m[0] for m in made], target="disc_temperature")
    return [(truth, r.as_json()) for (_, truth), r in zip(made, res, strict=True)]


def test_disc_generator_covers_the_heat_library(thesis_car):
    """The heat model's and the disc sensor's effects are each hidden once; the friction and actuator effects,
    which the disc temperature sees too, are hidden on the torque wheel (RIG_EFFECTS)."""
    assert {disc_effect_of_seed(s) for s in range(len(DISC_EFFECTS))} == set(DISC_EFFECTS)
    lib = set(library_names(thesis_car, "disc_temperature"))
    assert set(DISC_EFFECTS) <= lib
    assert not {"torque_wheel_sensor", "torque_wheel_delay"} & lib  # the torque wheel's sensor is not this one
    assert set(DISC_EFFECTS) - {"disc_temperature_sensor"} <= set(library_names(thesis_car, "torque_wheel"))


@pytest.mark.parametrize("seed", range(len(DISC_EFFECTS)))
def test_hidden_disc_effect_named_fitted_and_cut(disc, seed):
    """On the disc temperatures (thesis 6.3.3.1: the HIL rig's IR sensor) the pipeline names the hidden heat
    model or sensor effect as its only finding, fits it, and cuts the held-out error by at least 60 %."""
    truth, j = disc[seed]
    assert [f["effect"] for f in j["findings"]] == [truth["effect"]], (seed, truth, j["findings"])
    before, after = j["baseline"]["median_held_out_error"], j["final"]["median_held_out_error"]
    assert after <= 0.4 * before, (seed, truth, before, after)
    fitted = {q["name"]: q["value"] for q in j["findings"][0]["parameters"]}
    for name, value in truth["values"].items():
        tol = DISC_TOLERANCE[name] * (abs(value) if name.endswith("scale") else 1.0)
        assert abs(fitted[name] - value) <= tol, (seed, name, fitted[name], value)


def test_effect_free_disc_drives_give_no_finding(disc):
    truth, j = disc[-1]
    assert truth["effect"] is None and not j["findings"], j["findings"]
    assert j["baseline"]["median_held_out_error"] < 2.0  # the replay's floor: noise and quantisation


def test_the_discs_cool_in_the_air_the_log_measured(thesis_car):
    """The replay's plant cools discs towards each log's mean ambient (sim.ambient_temperature_c), not the preset's
    20 degC: on effect-free drives at 7-28 degC the disc-temperature error does not grow with the ambient's distance
    from 20 degC; with the preset's ambient it does (ambient_from_log=False, what the replay did before)."""
    from vehicle.identify import fit as F
    from vehicle.identify.replay import prepare_drives

    logs = [lg for seed in (1, 4) for lg in make_disc_drives(seed, None)[0]]
    off = np.array([abs(float(np.mean(lg.signal("ambient_temperature_c"))) - 20.0) for lg in logs])
    assert off.max() > 10.0 and off.min() < 3.5  # the generator's seeds give both kinds of drive
    rms = {}
    for from_log in (True, False):
        ds = prepare_drives(thesis_car, logs, "disc_temperature", ambient_from_log=from_log)
        assert [d.preset_values.get("sim.ambient_temperature_c") is not None for d in ds] == [from_log] * len(ds)
        preds = F.run_envs(thesis_car, ds, [F.EnvSpec.of(i) for i in range(len(ds))])
        rms[from_log] = np.array([np.sqrt(np.mean((pr.target - d.measured) ** 2)) for d, pr in zip(ds, preds,
                                                                                                   strict=True)])
    assert rms[True].max() < 1.25 * rms[True].min(), rms[True]
    assert rms[False][off.argmax()] > 1.8 * rms[False][off.argmin()], rms[False]


def test_disc_target_needs_a_disc_temperature(thesis_car):
    from vehicle.identify.replay import prepare_drives

    logs, _ = make_lap_drives(3, n_drives=1, laps=(1, 1))  # torque wheels, no disc temperatures
    with pytest.raises(ValueError, match="disc_temperature"):
        prepare_drives(thesis_car, logs, "disc_temperature")


def test_disc_target_runs_through_the_cli_on_a_signal_table(tmp_path, capsys, thesis_car):
    """A rig's drives written as the project's own signal table (one env per drive): `regen calibrate
    --target disc_temperature` names the hidden heat capacity, writes its report and an extended preset with
    the fitted disc masses, which every command accepts."""
    import json

    from regen.cli import main

    seed = next(s for s in range(len(DISC_EFFECTS)) if disc_effect_of_seed(s) == "disc_heat_capacity")
    logs, truth = make_disc_drives(seed, "disc_heat_capacity")
    names = sorted({n for lg in logs for n in lg.names})
    rows = ["env,time_s," + ",".join(names)]
    for e, lg in enumerate(logs):
        rows += [",".join([str(e), f"{t:.3f}", *(f"{lg.signals[n][k]:.6g}" for n in names)])
                 for k, t in enumerate(lg.time_s)]
    table = tmp_path / "rig.csv"
    table.write_text("\n".join(rows) + "\n")
    rc = main(["calibrate", "--preset", "saab-93-ehb", "--log", str(table), "--format", "signals",
               "--target", "disc_temperature", "--candidates", "convection_scale,disc_heat_capacity",
               "--out", str(tmp_path / "out"), "--json"])
    assert rc == 0
    j = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert [f["effect"] for f in j["findings"]] == ["disc_heat_capacity"], j["findings"]
    p = load_preset(j["extended_preset"])
    scale = float(np.mean(p.front_disc.mass_kg)) / float(np.mean(thesis_car.front_disc.mass_kg))
    assert abs(scale - truth["values"]["heat_capacity_scale"]) <= 0.05 * truth["values"]["heat_capacity_scale"]
    assert (tmp_path / "out" / "report.md").exists()
