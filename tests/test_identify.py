"""vehicle.identify: hidden effects found and named, no false alarms, an out-of-library effect left unexplained,
and the pipeline on a real-data excerpt.

The "measured" drives come from tests/identify_synth.py: the plant with an effect drawn from a seed that the
code under test never sees, sensor noise and quantisation, twelve 30 s drives of different cycles and ambient
temperatures. The pipeline gets the nominal preset only. Every library effect is drawn (seeds 0..11).
"""

from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from identify_checks import injected_fit  # noqa: E402
from identify_synth import ELECTRIC_TRUTH, TRUTH, effect_of_seed, make_drives  # noqa: E402

from vehicle.identify import calibrate, calibrate_many, calibrate_stages, stages_json  # noqa: E402
from vehicle.identify import fit as F  # noqa: E402
from vehicle.identify.library import by_name, library_names  # noqa: E402
from vehicle.params import load_preset  # noqa: E402

# parameter tolerance per effect (absolute), stated here and in docs/calibration.md
TOLERANCE = {"auxiliary_base_load": 80.0, "auxiliary_load_vs_ambient": 10.0, "heating_signal_gain": 0.05,
             "mass": 60.0, "aero_drag": 0.06, "rolling_resistance": 0.0012, "grade_offset": 0.0012,
             "inverter_efficiency": 0.015, "drivetrain_efficiency": 0.015, "regen_lift_off": 0.1,
             "regen_charge_power_limit": 0.1, "battery_current_sensor": 0.015,
             "motor_copper_loss": 0.005, "inverter_conduction_loss": 0.5, "inverter_regen_efficiency": 0.015,
             "speed_sensor_gain": 0.01, "regen_limit_vs_soc": 2.0, "regen_limit_vs_temperature": 0.006,
             "regen_fade_speed": 0.5, "grade_relief": 0.15,
             "road_load": 60.0}


@pytest.fixture(scope="module")
def bev():
    return load_preset("bev-compact")


def test_generator_covers_the_library(bev):
    assert set(TRUTH) == set(library_names(bev, "battery_energy"))
    assert {effect_of_seed(s) for s in range(len(TRUTH))} == set(TRUTH)


@pytest.fixture(scope="module")
def hidden(bev):
    """Per seed 0..len(TRUTH) - 1: (truth, result); the calibrations share one batched screening run."""
    made = [make_drives(seed, effect_of_seed(seed)) for seed in range(len(TRUTH))]
    return [(truth, res.as_json()) for (_, truth), res in zip(made, calibrate_many(bev, [m[0] for m in made]),
                                                                strict=True)]


@pytest.mark.parametrize("seed", range(len(TRUTH)))
def test_hidden_effect_named_fitted_and_cut(hidden, seed):
    truth, j = hidden[seed]
    params = injected_fit(truth, j, seed)
    # the injected effect's own fit estimates the parameter (auxiliary_base_load: the change the generator added)
    assert abs(params[0]["value"] - truth["value"]) <= TOLERANCE[truth["effect"]], (seed, truth, params[0])


CONTROL_SEEDS = range(20)


@pytest.fixture(scope="module")
def effect_free_and_drift(bev):
    """20 effect-free seeds and the out-of-library drift (seed 7): one batched screening run."""
    sets = [make_drives(seed, None)[0] for seed in CONTROL_SEEDS] + [make_drives(7, "drift")[0]]
    return [r.as_json() for r in calibrate_many(bev, sets)]


def test_effect_free_drives_give_no_finding(effect_free_and_drift):
    """False-alarm control: 20 seeds of effect-free drives, at most one with any finding."""
    alarms = {seed: [f["effect"] for f in j["findings"]]
              for seed, j in zip(CONTROL_SEEDS, effect_free_and_drift, strict=False) if j["findings"]}
    assert len(alarms) <= 1, alarms


def test_out_of_library_drift_lands_in_unexplained(effect_free_and_drift):
    j = effect_free_and_drift[-1]
    assert j["findings"] == [], j["findings"]
    assert "elapsed_time_s" in [u["signal"] for u in j["unexplained"]], j["unexplained"]


def test_electric_side_alone_finds_each_of_its_effects_exactly(bev):
    """electric_energy drives the motor at the logged torque and speed: no plant run, no road load. Every
    effect of its library hidden once (sizes from the generator's seeds), each named (or its not-separable
    partner) and fitted within its tolerance, the held-out error cut by >= 60 %; two effect-free seeds give
    no finding, the same models' evaluation within 0.5 % of the plant's own energy."""
    lib = library_names(bev, "electric_energy")
    cases = [(s, effect_of_seed(s)) for s in range(len(TRUTH)) if effect_of_seed(s) in lib]
    cases += [(len(TRUTH) + k, e) for k, e in enumerate(ELECTRIC_TRUTH)]
    assert {e for _, e in cases} == set(lib)
    made = [make_drives(s, e) for s, e in cases] + [make_drives(s, None) for s in range(2)]
    # a speed signal's gain reaches the electric side only through the motor speed a log without one derives
    made = [([dataclasses.replace(lg, signals={k: v for k, v in lg.signals.items() if k != "motor_speed_rad_s"})
              for lg in logs] if truth["effect"] == "speed_sensor_gain" else logs, truth) for logs, truth in made]
    res = [r.as_json() for r in calibrate_many(bev, [m[0] for m in made], target="electric_energy")]
    for (_, truth), j in zip(made[:len(cases)], res[:len(cases)], strict=True):
        params = injected_fit(truth, j)
        assert abs(params[0]["value"] - truth["value"]) <= TOLERANCE[truth["effect"]], (truth, params[0])
    for j in res[len(cases):]:
        assert j["findings"] == [] and j["baseline"]["median_held_out_error"] < 0.5, j


def test_two_effects_at_once_found_stage_by_stage_each_on_the_signal_that_sees_it(bev):
    """A heavier car with a load that grows away from 20 degC (sizes from the generator's seed): on energy
    alone a lossier inverter stands in for both (0.80, at its bound). The motor's shaft power sees the mass
    (alone, or as the road-load set with its other two terms at the preset's); with that mass in place the
    energy names the load. Each within its tolerance, the held-out energy
    error cut by >= 60 % from the nominal preset's."""
    logs, truth = make_drives(21, ("mass", "auxiliary_load_vs_ambient"))
    j = stages_json(calibrate_stages(bev, logs, ["motor_power", "battery_energy"]))
    got = [(f["target"], f["effect"]) for f in j["findings"]]
    # the shaft power's finding is the mass, or the road load (mass, rolling resistance, drag area) reported not
    # separable from it, with the others at the preset's
    shaft = got[0][1]
    assert got[0][0] == "motor_power" and (shaft == "mass" or ["mass"] == [n for pair in j["stages"][0]["not_separable"]
                                           for n in pair if shaft in pair and n != shaft]), (got, j["stages"][0])
    assert got[1:] == [("battery_energy", "auxiliary_load_vs_ambient")], got
    fitted = {p["name"]: p["value"] for f in j["findings"] for p in f["parameters"]}
    assert abs(fitted["chassis.mass_kg"] - truth["values"]["mass"]) <= TOLERANCE["mass"], (fitted, truth)
    for key in ("chassis.rolling_resistance_coefficient", "chassis.drag_area_m2"):
        assert fitted.get(key, float(np.mean(getattr(bev.chassis, key.split(".")[1])))) == pytest.approx(
            float(np.mean(getattr(bev.chassis, key.split(".")[1]))), rel=0.03), (key, fitted)
    assert abs(fitted["auxiliary_power_per_k_w"] - truth["values"]["auxiliary_load_vs_ambient"]) <= TOLERANCE[
        "auxiliary_load_vs_ambient"], (fitted, truth)
    assert [s["target"] for s in j["stages"]] == ["motor_power", "battery_energy"]
    assert j["final"]["effects"] == [shaft, "auxiliary_load_vs_ambient"]
    assert j["final"]["median_held_out_error"] <= 0.4 * j["baseline"]["median_held_out_error"], j["final"]


def test_two_effects_that_only_show_together_found_as_a_pair(bev):
    """More drag with a logged heating power that overstates the heater (sizes from the generator's seed):
    neither alone is a finding on the drive energy, the two together are, each within its tolerance."""
    logs, truth = make_drives(21, ("aero_drag", "heating_signal_gain"))
    j = calibrate(bev, logs, max_effects=2).as_json()
    assert sorted(f["effect"] for f in j["findings"]) == ["aero_drag", "heating_signal_gain"], j["findings"]
    for f in j["findings"]:
        assert abs(f["parameters"][0]["value"] - truth["values"][f["effect"]]) <= TOLERANCE[f["effect"]], (f, truth)
        assert "found as a pair" in f["evidence"]
    assert j["final"]["median_held_out_error"] <= 0.4 * j["baseline"]["median_held_out_error"], j["final"]


def test_batched_sets_calibrate_as_one_set(bev):
    """calibrate_many batches the screening runs only: each set's result is what calibrate gives it alone."""
    a, b = make_drives(4, effect_of_seed(4), n_drives=4)[0], make_drives(5, None, n_drives=3)[0]
    kw = {"candidates": ["auxiliary_base_load", "mass"]}
    alone, batched = calibrate(bev, a, **kw).as_json(), calibrate_many(bev, [b, a], **kw)[1].as_json()
    assert batched["baseline"] == alone["baseline"] and batched["candidates"] == alone["candidates"]
    assert batched["findings"] == alone["findings"] and batched["final"] == alone["final"]


def test_bootstrap_and_folds():
    rng = np.random.default_rng(0)
    a = rng.normal(5, 1, 12)
    assert F.paired_bootstrap_p(a, a * 0.5) < 0.01
    assert F.paired_bootstrap_p(a, a) == 1.0
    assert F.paired_bootstrap_p(a * 0.5, a) > 0.9
    folds = F.folds_of(10, 3)
    assert sorted(np.concatenate(folds).tolist()) == list(range(10)) and len(folds) == 3
    assert len(F.folds_of(5, None)) == 5


def test_unknown_candidate_refused(bev):
    with pytest.raises(ValueError, match="candidate 'warp_drive' is not in the library"):
        by_name(bev, "battery_energy", ["warp_drive"])


def test_real_excerpt_runs_through_the_cli(tmp_path):
    """The shipped i3 excerpt cut into three drives: the command runs and reports its JSON schema."""
    from regen.cli import main
    from vehicle.logs import read_bmw_i3

    src = Path(__file__).resolve().parent / "data" / "bmw_i3_excerpt.csv"
    lines = src.read_bytes().decode("latin-1").splitlines(keepends=True)
    n = (len(lines) - 1) // 3
    folder = tmp_path / "logs"
    folder.mkdir()
    for k in range(3):
        (folder / f"Trip{k}.csv").write_bytes("".join([lines[0]] + lines[1 + k * n:1 + (k + 1) * n]).encode("latin-1"))
    (folder / "broken.csv").write_text("not a log\n")
    assert read_bmw_i3(folder / "Trip0.csv").n_samples == n
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = main(["calibrate", "--preset", "bev-compact", "--log", str(folder), "--format", "bmw-i3",
                   "--candidates", "auxiliary_base_load,mass", "--out", str(tmp_path / "out"), "--json"])
    assert rc == 0
    j = json.loads(buf.getvalue().strip().splitlines()[-1])
    assert set(j) >= {"baseline", "findings", "unexplained", "not_separable", "final", "extended_preset"}
    assert len(j["baseline"]["per_drive"]) == 3 and j["skipped"][0]["file"].endswith("broken.csv")
    assert Path(j["extended_preset"]).exists()
    load_preset(j["extended_preset"])  # every command accepts the written preset
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = main(["calibrate", "--preset", "bev-compact", "--log", str(folder), "--format", "bmw-i3",
                   "--target", "motor_power,electric_energy", "--candidates", "mass,auxiliary_base_load",
                   "--out", str(tmp_path / "staged"), "--json"])
    assert rc == 0
    j = json.loads(buf.getvalue().strip().splitlines()[-1])
    assert j["targets"] == ["motor_power", "electric_energy"] and len(j["stages"]) == 2
    assert set(j["battery_energy"]["per_drive_extended"]) == set(j["battery_energy"]["per_drive_nominal"])
    assert set(j["baseline"]["per_drive"]) == set(j["final"]["held_out_error"]) and len(j["baseline"]["per_drive"]) == 3
    assert (tmp_path / "staged" / "report.md").exists() and load_preset(j["extended_preset"])
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        rc = main(["calibrate", "--log", str(folder), "--target", "motor_power,warp", "--out", str(tmp_path / "x")])
    assert rc == 2 and "--target 'motor_power,warp'" in err.getvalue()


def test_extended_preset_values_land_in_their_sections():
    import tomllib

    from vehicle.identify.report import _preset_text, _set_toml_value
    from vehicle.params import params_from_dict

    t = _preset_text("bev-compact")
    t = _set_toml_value(t, "battery.max_charge_c_rate_per_h", 1.5)  # after a table in [battery]
    t = _set_toml_value(t, "propulsion.auxiliary_power_w", 812.5)
    p = params_from_dict(tomllib.loads(t))
    assert p.battery.max_charge_c_rate_per_h == 1.5 and p.propulsion.auxiliary_power_w == 812.5
    assert p.chassis.mass_kg == load_preset("bev-compact").chassis.mass_kg


def _toy_drives(true_x, n_windows: int = 5):
    """Battery-energy drives whose prediction is linear in one parameter: y = x (W) per window, 1 s windows."""
    from types import SimpleNamespace

    out = []
    for x in true_x:
        meas = np.full(n_windows, float(x))
        out.append(SimpleNamespace(target="battery_energy", measured=meas, t_s=np.arange(n_windows + 1.0),
                                   measured_energy_j=float(meas.sum()), counted=np.ones(n_windows, bool)))
    return out


def test_energy_error_is_signed_predicted_minus_measured():
    from vehicle.identify.replay import drive_error_percent

    (d,) = _toy_drives([2.0])
    assert drive_error_percent(d, np.full(5, 2.2)) == pytest.approx(10.0)  # 10 % over-predicted: +10
    assert drive_error_percent(d, np.full(5, 1.5)) == pytest.approx(-25.0)  # 25 % under-predicted: -25
    # the plant's exact energy account, where given, decides (not the windows)
    assert drive_error_percent(d, np.full(5, 1.5), pred_energy_j=1.1 * d.measured_energy_j) == pytest.approx(10.0)


def test_motor_work_error_is_the_net_work_the_battery_sees_so_opposite_errors_do_not_cancel():
    """Driving windows under-predicted by 10 % and regenerating ones over-predicted by 20 %: the gross work is
    right (0.9 x 4 + 1.2 x 2 = 6, as measured), the net work the battery takes is 0.8 low, -13.3 % of the gross
    work; windows at rest are not scored. The fit sees each direction as a row of its own."""
    from types import SimpleNamespace

    from vehicle.identify.replay import drive_error_percent, drive_total

    d = SimpleNamespace(target="motor_power", measured=np.array([2.0, -1.0, 2.0, -1.0, 5.0]), t_s=np.arange(6.0),
                        measured_energy_j=None, counted=np.array([True, True, True, True, False]))
    w, ref, norm = drive_total(d)
    assert ref == pytest.approx([4.0, -2.0]) and norm == pytest.approx(6.0)  # signed work per direction, gross
    pred = np.array([1.8, -1.2, 1.8, -1.2, 0.0])
    assert w @ pred == pytest.approx([3.6, -2.4])
    assert drive_error_percent(d, pred) == pytest.approx(-80.0 / 6.0)
    assert drive_error_percent(d, np.array([2.0, -1.2, 2.0, -1.2, 9.0])) == pytest.approx(-40.0 / 6.0)
    # a regenerating window the plant drives through counts against the regenerated work
    assert drive_error_percent(d, np.array([2.0, 0.5, 2.0, -1.0, 0.0])) == pytest.approx(25.0)
    assert drive_error_percent(d, d.measured) == pytest.approx(0.0)


def test_cross_validation_scores_each_drive_on_a_fit_that_never_saw_it():
    """Leave-one-drive-out on a model linear in x (y = x): the held-out error of each drive is that of the
    least-squares fit on the other drives, worked by hand (their relative-error-weighted mean)."""
    from vehicle.identify.library import Effect, Param

    truth = np.array([1000.0, 1200.0, 900.0, 3000.0])  # W; the last drive is an outlier the others miss
    drives = _toy_drives(truth)
    eff = Effect("toy", "plant", "battery_energy", "", "", (Param("x", 1000.0, 0.0, 1e4),))
    lin = F.Linear(F.Model([eff], [np.array([1000.0])]), np.array([1000.0]), [np.full(5, 1000.0) for _ in drives],
                   [np.ones((5, 1)) for _ in drives])
    cv = F.cross_validate(lin, drives, F.folds_of(len(drives), None))
    for i, x_i in enumerate(truth):
        others = np.delete(truth, i)
        # each drive adds 5 window residuals (x - m) / (m sqrt 5) and its energy residual (x - m) / m: 2 (x - m)^2
        # / m^2 in all, minimised by the mean of the others weighted by 1 / m^2
        w = 1.0 / others**2
        x_fit = float(np.sum(w * others) / np.sum(w))
        assert cv.fold_x[i][0] == pytest.approx(x_fit, rel=1e-6)
        assert cv.errors[i] == pytest.approx(100.0 * (x_fit - x_i) / x_i, rel=1e-6)
    assert abs(cv.errors[3]) > 50.0  # the outlier is not predicted by the others


def test_each_measured_drive_is_replayed_in_its_own_air():
    """A log with elevation and ambient temperature fixes the air density of its env (ISO 2533); a model's own
    value for it takes precedence (vehicle.identify.replay.run_envs)."""
    import dataclasses

    from vehicle.identify.replay import EnvSpec, prepare_drives, run_envs
    from vehicle.logs import read_bmw_i3
    from vehicle.road import air_density_kg_m3

    log = read_bmw_i3(Path(__file__).parent / "data" / "bmw_i3_excerpt.csv")
    up = {**log.signals, "elevation_m": log.signal("elevation_m") + 2000.0}
    high = dataclasses.replace(log, name="high", signals=up)
    bev = load_preset("bev-compact")
    drives = prepare_drives(bev, [log, high], "battery_energy")
    amb = log.signal("ambient_temperature_c").mean()
    rho = [air_density_kg_m3(lg.signal("elevation_m").mean(), amb) for lg in (log, high)]
    assert [d.preset_values["chassis.air_density_kg_m3"] for d in drives] == pytest.approx(rho)
    np.testing.assert_allclose(drives[0].scenario.grade, drives[1].scenario.grade)  # the same road, higher up
    preds = run_envs(bev, drives, [EnvSpec.of(0), EnvSpec.of(1), EnvSpec.of(1, {"chassis.air_density_kg_m3": rho[0]})])
    assert preds[1].energy_j < preds[0].energy_j
    assert preds[2].energy_j == pytest.approx(preds[0].energy_j, rel=1e-9)


def test_a_speedometer_reading_high_is_replayed_at_the_true_speed():
    """speed_sensor_gain S: the plant follows logged / S, a grade from elevation over the logged distance is S
    times steeper, and the shaft power a log without motor speed gives (logged torque x logged speed) is S
    times the true one; with the motor speed logged it is not scaled."""
    from vehicle.identify.library import env_values
    from vehicle.identify.replay import _scenario_for, prepare_drives
    from vehicle.logs import read_bmw_i3

    log = read_bmw_i3(Path(__file__).parent / "data" / "bmw_i3_excerpt.csv")
    bev = load_preset("bev-compact")
    (eff,) = by_name(bev, "motor_power", ["speed_sensor_gain"])
    for lg, scaled in ((log, True), (dataclasses.replace(log, signals={
            **log.signals, "motor_speed_rad_s": log.signal("speed_mps") * 9.7 / 0.35}), False)):
        (d,) = prepare_drives(bev, [lg], "motor_power")
        vals = env_values([eff], [np.array([1.05])], d, bev)
        assert vals == {"input.speed_gain": pytest.approx(1.05)}
        sc = _scenario_for(d, vals)
        np.testing.assert_allclose(sc.target_speed_mps, d.scenario.target_speed_mps / 1.05)
        np.testing.assert_allclose(sc.grade, np.clip(d.scenario.grade * 1.05, -0.5, 0.5))
        y = np.array([1000.0, -500.0])
        np.testing.assert_allclose(eff.transform(np.array([1.05]), d, None, y), y * 1.05 if scaled else y)
    (e_energy,) = by_name(bev, "battery_energy", ["speed_sensor_gain"])
    assert e_energy.transform is None  # the measured battery energy does not depend on the speed signal


def test_the_accelerometers_relief_is_added_to_the_grade_at_its_weight():
    """grade_relief w: the replay's grade plus w times the log's accelerometer relief (MeasuredLog.grade_relief
    on the scenario grid), on both road-load targets; a log without an accelerometer keeps its grade and its
    env is the nominal one."""
    from vehicle.identify.library import env_values
    from vehicle.identify.replay import _scenario_for, prepare_drives
    from vehicle.logs import read_bmw_i3

    log = read_bmw_i3(Path(__file__).parent / "data" / "bmw_i3_excerpt.csv")
    bev = load_preset("bev-compact")
    for target in ("battery_energy", "motor_power"):
        (eff,) = by_name(bev, target, ["grade_relief"])
        (d,) = prepare_drives(bev, [log], target)
        np.testing.assert_allclose(d.grade_relief, np.interp(d.scenario.time_s, log.time_s - log.time_s[0],
                                                             log.grade_relief()))
        assert np.abs(d.grade_relief).max() > 1e-3  # the excerpt's accelerometer sees relief
        vals = env_values([eff], [np.array([0.5])], d, bev)
        assert vals == {"input.grade_relief": pytest.approx(0.5)}
        np.testing.assert_allclose(_scenario_for(d, vals).grade,
                                   np.clip(d.scenario.grade + 0.5 * d.grade_relief, -0.5, 0.5))
        blind = dataclasses.replace(log, signals={k: v for k, v in log.signals.items()
                                                  if k != "longitudinal_accel_mps2"})
        (d0,) = prepare_drives(bev, [blind], target)
        assert d0.grade_relief is None and _scenario_for(d0, vals) is d0.scenario
        assert F._spec(F.Model([eff], [np.array([0.5])]), d0, 0, bev).values == ()


def test_a_result_says_when_it_rests_on_few_drives_or_does_not_carry_to_the_held_out_ones():
    """Cautions are reported, never used to change the selection (which never sees the held-out drives)."""
    from vehicle.identify.pipeline import FEW_DRIVES, CalibrationResult, Finding
    from vehicle.identify.report import text_summary

    def result(n_train, final_error):
        f = Finding("mass", ["battery_current_a"], [], 4.4, 0.5, 88.0, 0.0002, "")
        return CalibrationResult(
            target="battery_energy", metric="m", drives=[f"t{i}" for i in range(n_train)],
            held_out_drives=["h0", "h1"], baseline_errors={"h0": 4.0, "h1": -5.0}, findings=[f], unexplained=[],
            not_separable=[], final_effects=["mass"], final_errors={"h0": final_error, "h1": -final_error},
            final_model=None, diagnosis_before={}, diagnosis_after={}, candidates=[], split="s")

    assert result(FEW_DRIVES, 3.0).as_json()["warnings"] == []
    # a finding's parameter at a bound of its range is flagged, one inside it is not
    at_bound = result(FEW_DRIVES, 3.0)
    at_bound.findings[0].parameters = [{"name": "current_gain", "value": 0.9, "bounds": [0.9, 1.1]},
                                       {"name": "current_offset_a", "value": 0.66, "bounds": [-10.0, 10.0]}]
    (b,) = at_bound.as_json()["warnings"]
    assert b.startswith("finding mass: current_gain = 0.9 sits at its bound 0.9")
    at_bound.findings[0].parameters[0]["value"] = 0.95
    assert at_bound.as_json()["warnings"] == []
    few = result(FEW_DRIVES - 3, 3.0).as_json()["warnings"]
    assert len(few) == 1 and f"only {FEW_DRIVES - 3} training drives" in few[0]
    worse = result(FEW_DRIVES, 21.4)
    (w,) = worse.as_json()["warnings"]
    assert "worse than the nominal one on the 2 held-out drives (4.50 % -> 21.40 %)" in w
    text = text_summary(worse)
    assert f"warning: {w}" in text and "cross-validated on the training drives" in text
    # staged: each stage's cautions, and an extended preset worse for the whole car
    from vehicle.identify.pipeline import stages_json

    first, last = result(FEW_DRIVES, 3.0), result(FEW_DRIVES, 3.0)
    last.extra = {"nominal_errors": {"h0": 4.0, "h1": -5.0},
                  "battery_energy": {"nominal": {"h0": 2.0, "h1": 3.0}, "extended": {"h0": 4.0, "h1": 6.0}}}
    (c,) = stages_json([first, last])["warnings"]
    assert c == "the extended preset predicts the whole car's battery energy worse than the nominal one " \
                "(2.50 % -> 5.00 % held out)"
