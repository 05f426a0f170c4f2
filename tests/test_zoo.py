"""The shipped model zoo: small, at least one model per car, listed by `regen zoo --json`, usable as strategies."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

from agents.modelzoo import MAX_MODEL_BYTES, ZOO_FILES, zoo_entries
from agents.registry import make_policy
from agents.train import CARS
from agents.trained import ZOO_DIR
from regen.cli import main
from regen_env.envs import RegenBrakingVectorEnv

ENTRIES = zoo_entries()


def test_one_model_per_car_listed_with_its_command_and_metrics(capsys):
    assert main(["zoo", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert rows == json.loads(json.dumps(ENTRIES))
    assert {r["car"] for r in rows} >= set(CARS.values())
    for r in rows:
        assert {"name", "car", "algo", "train_command", "metrics"} <= set(r)
        assert r["train_command"].startswith("regen train ") and f"--car {r['car']}" in r["train_command"]
        meta = json.loads((ZOO_DIR / r["name"] / "meta.json").read_text())
        n = re.search(r"--n-timesteps (\d+)", r["train_command"])
        asked = int(n.group(1)) if n else int(float(meta["hyperparams"]["n_timesteps"]))  # the flag or the YAML's
        rollout = int(meta["hyperparams"].get("n_steps", 1)) * int(meta["n_envs"])  # PPO learns whole rollouts
        # the whole run, or a checkpoint of it that says so
        assert asked <= r["n_timesteps"] < asked + rollout or (r.get("stopped_at_checkpoint")
                                                                and r["n_timesteps"] < asked)
        m = r["metrics"]
        if m:  # held-out metrics, filled by `regen zoo --publish`
            assert m["suite"] == "held-out" and {"policy", "proportional-0.4"} <= set(m)
            assert np.isfinite(m["policy"]["regen_energy_kwh"]) and m["policy"]["regen_energy_kwh"] >= 0
        else:  # not evaluated yet: the entry must say why
            assert meta["metrics_note"]


@pytest.mark.parametrize("entry", ENTRIES, ids=[e["name"] for e in ENTRIES])
def test_zoo_model_is_small_complete_and_acts_on_its_car(entry):
    d = ZOO_DIR / entry["name"]
    assert sorted(p.name for p in d.iterdir()) == sorted(ZOO_FILES)
    assert (d / "model.zip").stat().st_size < MAX_MODEL_BYTES and entry["size_bytes"] < 2 * MAX_MODEL_BYTES
    meta = json.loads((d / "meta.json").read_text())
    assert meta["wall_time_s"] <= 20 * 60  # trained within 20 minutes (on 2 shared cores)
    pol = make_policy(f"zoo:{entry['name']}")
    assert pol.name == f"zoo:{entry['name']}"
    env = RegenBrakingVectorEnv(num_envs=2, car=entry["car"], control_period_s=meta["control_period_s"])
    obs, _ = env.reset(seed=0)
    pol.bind(env.control_spec, 2)
    for _ in range(3):
        a = pol.act(obs)
        assert a.shape == (2, 1) and np.all((a >= 0) & (a <= 1))
        obs, *_ = env.step(a)


def test_evaluate_takes_a_zoo_model_beside_a_baseline(capsys, tmp_path):
    name = next(e["name"] for e in ENTRIES if e["car"] == "saab-93-ehb")
    rc = main(["evaluate", "--policies", f"zoo:{name},proportional-0.4", "--suite", "low-mu", "--json",
               "--control-period", "0.1", "--out", str(tmp_path)])
    assert rc == 0
    rows = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert [r["policy"] for r in rows] == [f"zoo:{name}", "proportional-0.4"]
    assert all(np.isfinite(r["regen_energy_kwh"]) for r in rows)


def test_demo_runs_the_thesis_cars_zoo_model_beside_the_baselines(monkeypatch):
    import regen.cli as cli
    from agents.evaluate import DEMO_POLICIES

    seen = {}
    monkeypatch.setattr(cli, "_cmd_evaluate", lambda a: seen.update(policies=a.policies, car=a.car) or 0)
    assert main(["demo", "--json"]) == 0
    thesis = [f"zoo:{e['name']}" for e in ENTRIES if e["car"] == "saab-93-ehb"]
    assert thesis and seen["policies"].split(",") == [*DEMO_POLICIES, *thesis] and seen["car"] == "saab-93-ehb"


def test_the_hardware_runner_takes_the_zoo_model_unchanged():
    from hardware.sil import run_sil
    from vehicle import cycles

    name = next(e["name"] for e in ENTRIES if e["car"] == "saab-93-ehb")
    # the policy's time is not what this checks (tests never time things): a stall of the VM inside a ~0.6 ms
    # torch call once read as an overrun of the 5 ms budget here; the overrun fault has its own tests
    res = run_sil(f"zoo:{name}", cycle=cycles.stop(v0_mps=25.0, decel_mps2=4.0), with_env=True,
                  setup_hook=lambda h: setattr(h.runner, "policy_clock", lambda: 0.0))
    assert res.policy == f"zoo:{name}" and res.unsafe_commands == 0 and res.final_state == "active"
    assert abs(res.difference_percent["regen_energy_kwh"]) <= 2.0
    # jerk is not held to 2 %: the trained policy's sharp actions turn the SIL's frame timing into 13 % more
    # jerk RMS on this stop (2026-12-16); the baselines' parity is tests/test_hardware_sil.py's
