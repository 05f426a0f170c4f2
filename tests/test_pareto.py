"""`regen pareto`: fronts, hypervolume, targets, suites from folders, the end-to-end benchmark and a Ray sweep."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from agents.pareto import (
    _baseline_families,
    brakes_rear_axle,
    hypervolume,
    load_drives,
    nondominated,
    run_pareto,
    run_sweep,
    score,
    targets,
)
from regen.cli import main

DATA = Path(__file__).parent / "data"


def test_nondominated_lower_feel_higher_energy():
    feel = [1.0, 2.0, 2.0, 3.0, 0.5, 3.0]
    energy = [1.0, 2.0, 1.5, 1.9, 0.2, 2.0]
    # (2, 1.5) is beaten by (2, 2); (3, 1.9) by (2, 2); (3, 2) ties on energy with (2, 2) at worse feel
    assert nondominated(feel, energy).tolist() == [True, True, False, False, True, False]
    assert nondominated([1.0, 1.0], [1.0, 1.0]).tolist() == [True, True]  # equal points dominate neither


def test_hypervolume_of_a_staircase():
    # front (1, 1), (2, 3) against ref (4, 0): [1, 2) x 1 + [2, 4) x 3 = 1 + 6
    assert hypervolume([1.0, 2.0], [1.0, 3.0], 4.0, 0.0) == pytest.approx(7.0)
    # a dominated point adds nothing; a point beyond the reference neither
    assert hypervolume([1.0, 2.0, 3.0, 5.0], [1.0, 3.0, 2.0, 9.0], 4.0, 0.0) == pytest.approx(7.0)
    assert hypervolume([], [], 4.0, 0.0) == 0.0
    # one point: a rectangle
    assert hypervolume([1.0], [2.0], 3.0, 0.5) == pytest.approx(2.0 * 1.5)


def _row(name, feel, energy, valid=True, slip=0.01, consumption=17.0, rear_excess=-0.05, adhesion=0.2):
    return {"policy": name, "pedal_map_deviation_mps2": feel, "recovered_share": energy, "valid": valid,
            "peak_rear_slip": slip, "consumption_kwh_per_100km": consumption, "rear_share_excess_max": rear_excess,
            "rear_adhesion_excess_s": adhesion}


def test_score_fronts_dominance_invalid_and_targets():
    rows = [_row("no-regen", 0.3, 0.0), _row("proportional-0.4", 0.5, 20.0), _row("proportional-0.8", 0.8, 30.0),
            _row("ppo-a", 0.45, 23.0), _row("ppo-b", 0.9, 25.0), _row("ppo-c", 0.2, 99.0, valid=False),
            _row("zoo:x", 0.5, 21.0, slip=0.5), _row("ppo-d", 0.45, 23.0, consumption=17.1)]
    kinds = {"no-regen": "baseline", "proportional-0.4": "baseline", "proportional-0.8": "baseline",
             "ppo-a": "trained", "ppo-b": "trained", "ppo-c": "trained", "zoo:x": "zoo", "ppo-d": "trained"}
    pts, hv, ref = score(rows, kinds, "pedal_map_deviation_mps2", "recovered_share")
    by = {p["name"]: p for p in pts}
    assert by["ppo-c"]["dominated"] is None and not by["ppo-c"]["on_front"]  # invalid: out of the ranking
    assert by["ppo-a"]["dominated"] is False and by["proportional-0.4"]["dominated"] is True
    assert by["ppo-b"]["dominated"] is True  # proportional-0.8 has better feel and more energy
    # the learned front: ppo-b is on it (more energy than ppo-a) though a baseline dominates it; zoo:x is not
    assert by["ppo-a"]["on_front"] and by["ppo-b"]["on_front"] and by["zoo:x"]["on_front"] is False
    assert by["proportional-0.8"]["on_front"] and by["proportional-0.4"]["on_front"]  # the baselines front
    assert ref == {"feel": pytest.approx(0.9 * 1.05), "energy": 0.0}
    assert hv["baselines"] == pytest.approx(hypervolume([0.3, 0.5, 0.8], [0.0, 20.0, 30.0], 0.945, 0.0))
    t = targets(pts)
    assert t["ppo-a"]["dominated_by_baselines"] == [] and t["ppo-b"]["dominated_by_baselines"] == ["proportional-0.8"]
    assert t["ppo-b"]["dominated_by_baselines_less_safe"] == []  # proportional-0.8 is as safe as the baseline
    assert t["ppo-a"]["energy_vs_proportional-0.4"] == pytest.approx(0.15)
    # the baselines' line: ppo-a 23 against 15 (no-regen to proportional-0.4 at 0.45); ppo-b beyond the strongest
    assert t["ppo-a"]["energy_over_baseline_line"] == pytest.approx(8.0)
    assert t["ppo-b"]["energy_over_baseline_line"] == pytest.approx(-5.0)
    # between two swept levels: undominated, yet under the line joining them
    pts, *_ = score([*rows[:3], _row("ppo-i", 0.7, 26.0), _row("ppo-j", 0.25, 1.0)],
                    {**kinds, "ppo-i": "trained", "ppo-j": "trained"}, "pedal_map_deviation_mps2", "recovered_share")
    ti = targets(pts)
    assert ti["ppo-i"]["dominated_by_baselines"] == []
    assert ti["ppo-i"]["energy_over_baseline_line"] == pytest.approx(26.0 - (20.0 + 10.0 * 0.2 / 0.3))
    assert ti["ppo-j"]["energy_over_baseline_line"] is None  # gentler than the car alone: no line there
    assert t["ppo-a"]["target_10pct_met"] and not t["ppo-b"]["target_10pct_met"]
    assert not t["ppo-c"]["target_10pct_met"]  # invalid runs never meet a target
    assert not t["zoo:x"]["safety_no_worse_than_proportional-0.4"] and not t["zoo:x"]["target_10pct_met"]
    # ppo-d recovers as much as ppo-a at its feel but consumes more than the baseline: no target
    assert t["ppo-a"]["consumption_no_worse"] and not t["ppo-d"]["consumption_no_worse"]
    assert not t["ppo-d"]["target_10pct_met"]
    # the rear brake share: more rear-biased than the baseline but still under the ideal is no worse; over it is
    base = _row("proportional-0.4", 0.5, 20.0)
    for excess, ok in ((-0.01, True), (0.02, False)):
        pts, *_ = score([base, _row("ppo-e", 0.45, 23.0, rear_excess=excess)],
                        {"proportional-0.4": "baseline", "ppo-e": "trained"}, "pedal_map_deviation_mps2",
                        "recovered_share")
        assert targets(pts)["ppo-e"]["safety_no_worse_than_proportional-0.4"] is ok
    # the rear axle's adhesion utilisation beyond the front's (UN R13-H): more seconds of it are worse
    for adhesion, ok in ((0.1, True), (0.3, False)):
        pts, *_ = score([base, _row("ppo-f", 0.45, 23.0, adhesion=adhesion)],
                        {"proportional-0.4": "baseline", "ppo-f": "trained"}, "pedal_map_deviation_mps2",
                        "recovered_share")
        assert targets(pts)["ppo-f"]["safety_no_worse_than_proportional-0.4"] is ok
    # the car alone is the floor: a baseline whose largest rear share lies below the car's own (no-regen's, the
    # BEV's lift-off regen at a speed the drive differs by) does not make the car's own figure a worse one
    kinds = {"no-regen": "baseline", "proportional-0.4": "baseline", "ppo-g": "trained", "ppo-h": "trained"}
    rows = [_row("no-regen", 0.3, 0.0, rear_excess=0.51235), _row("proportional-0.4", 0.5, 20.0, rear_excess=0.51229),
            _row("ppo-g", 0.45, 23.0, rear_excess=0.51235), _row("ppo-h", 0.45, 23.0, rear_excess=0.5187)]
    t = targets(score(rows, kinds, "pedal_map_deviation_mps2", "recovered_share")[0])
    key = "safety_no_worse_than_proportional-0.4"
    assert t["ppo-g"][key] and not t["ppo-h"][key]
    # a baseline that dominates on energy and feel by braking the rear harder is named as the less safe one
    more = [*rows, _row("retarder-0.02", 0.4, 30.0, rear_excess=0.519)]
    t = targets(score(more, {**kinds, "retarder-0.02": "baseline"}, "pedal_map_deviation_mps2",
                      "recovered_share")[0])
    assert t["ppo-g"]["dominated_by_baselines"] == ["retarder-0.02"]
    assert t["ppo-g"]["dominated_by_baselines_less_safe"] == ["retarder-0.02"]
    rows = [r for r in rows if r["policy"] != "no-regen"]  # without the car alone: the baseline's figure decides
    t = targets(score(rows, kinds, "pedal_map_deviation_mps2", "recovered_share")[0])
    assert not t["ppo-g"][key]


def _trace_folder(tmp_path: Path) -> Path:
    folder = tmp_path / "traces"
    folder.mkdir()
    t = np.arange(0.0, 41.0, 1.0)
    v = np.concatenate([np.linspace(0, 15, 11), np.full(15, 15.0), np.linspace(15, 0, 15)])
    rows = "\n".join(f"{a:g},{b:.3f}" for a, b in zip(t, v, strict=True))
    (folder / "stop_and_go.csv").write_text("time_s,speed_mps\n" + rows + "\n")
    return folder


def test_suite_from_folders_of_traces_and_measured_logs(tmp_path):
    drives, name = load_drives(str(_trace_folder(tmp_path)))
    assert name.endswith("traces") and len(drives) == 1
    assert drives[0].scenario.duration_s == pytest.approx(40.0) and drives[0].scenario.mode == "follow"
    logs = tmp_path / "i3"
    logs.mkdir()
    shutil.copy(DATA / "bmw_i3_excerpt.csv", logs / "bmw_i3_excerpt.csv")
    drives, _ = load_drives(str(logs), "bmw-i3")
    assert len(drives) == 1 and drives[0].scenario.duration_s > 300
    held, name = load_drives("held-out")
    assert name == "held-out" and [d.scenario.name for d in held] == ["hwfet", "us06", "nedc", "tsdc"]
    with pytest.raises(ValueError, match="neither a suite"):
        load_drives(str(tmp_path / "missing"))


def test_pareto_end_to_end_on_a_folder(tmp_path):
    res = run_pareto(car="saab-93-ehb", suite=str(_trace_folder(tmp_path)), weights=[], gains=[0.2, 0.4],
                     out=tmp_path / "out", zoo=False, progress=False, coast_decels=[0.3, 0.6],
                     retarders=[0.02], speed_gains=[0.04])
    names = [p["name"] for p in res.points]
    assert names == ["no-regen", "proportional-0.2", "proportional-0.4", "speed-gain-0.04", "coast-0.3", "coast",
                     "retarder-0.02", "coast+lift-off-only", "speed-scheduled"]
    assert res.plot_path.is_file() and res.plot_path.stat().st_size > 10_000
    lines = {k: sorted(p["name"] for p in v) for k, v in _baseline_families(res.points).items()}
    assert lines == {"proportional-<x>": ["proportional-0.2", "proportional-0.4"], "coast-<x>": ["coast", "coast-0.3"]}
    # a swept rule inside a wrapper is its own line; a wrapped rule at one level or without a level is none
    pts = [{"name": n, "kind": "baseline", "valid": True} for n in
           ("speed-gain-0.04", "speed-gain-0.06", "speed-gain-0.04+rear-cap", "speed-gain-0.06+rear-cap",
            "proportional-0.4+slip+panic", "coast+lift-off-only")]
    fams = {k: sorted(p["name"] for p in v) for k, v in _baseline_families(pts).items()}
    assert fams == {"speed-gain-<x>": ["speed-gain-0.04", "speed-gain-0.06"],
                    "speed-gain-<x>+rear-cap": ["speed-gain-0.04+rear-cap", "speed-gain-0.06+rear-cap"]}
    saved = json.loads(res.json_path.read_text())
    assert saved["feel_metric"] == "feel_deviation_mps2" and len(saved["points"]) == 9
    assert saved["energy_metric"] == "energy_saved_share"  # net of the propulsion braking causes
    front = [p for p in res.points if p["on_front"]]
    assert front and all(not p["dominated"] for p in front)
    by = {p["name"]: p for p in res.points}
    assert by["proportional-0.4"]["energy"] > by["proportional-0.2"]["energy"] > by["no-regen"]["energy"] == 0.0
    assert by["coast"]["energy"] > by["coast-0.3"]["energy"] > 0.0  # half the coast deceleration: less regen ...
    assert by["coast"]["feel"] > by["coast-0.3"]["feel"]  # ... and a smaller change to the car's coast-down
    assert res.hypervolume["baselines"] > 0 and res.hypervolume["learned"] == 0.0


def test_pareto_sweeps_the_rear_capped_speed_gain_on_a_rear_driven_car_only(tmp_path):
    """The BEV's motor brakes the rear axle: its baselines hold speed-gain-<c>+rear-cap beside the uncapped
    sweep, and the cap only takes regen away (no more energy, no higher peak rear slip); on the thesis car
    (front axle, the cap passes everything) the end-to-end test above lists no capped point."""
    assert brakes_rear_axle("bev-compact") and not brakes_rear_axle("saab-93-ehb")
    res = run_pareto(car="bev-compact", suite=str(_trace_folder(tmp_path)), weights=[], gains=[0.4],
                     out=tmp_path / "out", zoo=False, progress=False, coast_decels=[], retarders=[],
                     speed_gains=[1.0], rear_capped_speed_gains=[1.0])
    by = {p["name"]: p for p in res.points}
    assert "speed-gain-1+rear-cap" in by and "speed-gain-1" in by
    capped, bare = by["speed-gain-1+rear-cap"], by["speed-gain-1"]
    assert 0.0 < capped["energy"] < bare["energy"]
    assert capped["metrics"]["peak_rear_slip"] <= bare["metrics"]["peak_rear_slip"] + 1e-9
    assert main(["pareto", "--rear-capped-speed-gains", "0", "--weights", "", "--out", str(tmp_path)]) == 2


def test_pareto_cli_misuse_is_one_line_and_exit_2(tmp_path, capsys):
    assert main(["pareto", "--suite", str(tmp_path / "nope"), "--weights", "", "--out", str(tmp_path)]) == 2
    assert "neither a suite" in capsys.readouterr().err
    assert main(["pareto", "--car", "tesla", "--weights", ""]) == 2
    assert main(["pareto", "--coast-decels", "0.3,0", "--weights", "", "--out", str(tmp_path)]) == 2
    assert "--coast-decels: 0.0 is not a deceleration > 0" in capsys.readouterr().err
    assert main(["pareto", "--retarders", "-0.01", "--weights", "", "--out", str(tmp_path)]) == 2
    assert "--retarders: -0.01 is not a deceleration per speed > 0" in capsys.readouterr().err
    assert main(["pareto", "--speed-gains", "nan", "--weights", "", "--out", str(tmp_path)]) == 2
    assert "--speed-gains: nan is not a gain per speed > 0" in capsys.readouterr().err
    assert main(["pareto", "--runs", "a/run,b/run", "--weights", "", "--out", str(tmp_path)]) == 2
    assert "two runs share a directory name" in capsys.readouterr().err


def test_ray_tune_two_trial_sweep_on_a_local_ray(tmp_path):
    import ray  # the ray extra (pip install "regen-env[ray]"), installed by make install
    ray.init(num_cpus=2, include_dashboard=False,
             runtime_env={"env_vars": {"PYTHONPATH": str(Path(__file__).resolve().parents[1])}})
    try:
        configs = [{"weight": w, "env_id": "RegenBraking-v0", "algo": "ppo", "n_timesteps": 64, "seed": 0,
                    "n_envs": 2, "hyperparams": {"n_steps": 32, "batch_size": 32, "n_epochs": 1},
                    "out": str(tmp_path / f"w{w:g}")} for w in (0.5, 2.0)]
        done = run_sweep(configs, backend="ray", storage=tmp_path / "ray")
    finally:
        ray.shutdown()
    assert [d["weight"] for d in done] == [0.5, 2.0]
    for d, w in zip(done, (0.5, 2.0), strict=True):
        meta = json.loads((Path(d["run_dir"]) / "meta.json").read_text())
        assert meta["n_timesteps"] == 64
        assert meta["reward_weights"]["decel_error_per_mps2_sq_s"] == pytest.approx(2.0 * w)  # default 2 x w
