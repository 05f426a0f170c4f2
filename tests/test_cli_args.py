"""Arguments of train, pareto, zoo, sil, deploy and calibrate are checked before any work: one line
`regen: error: ...` naming the flag (or key), the value and what was expected, exit code 2, nothing written."""

from __future__ import annotations

import os
import shlex
from pathlib import Path

import pytest

from regen.cli import main

ROOT = Path(__file__).resolve().parents[1]
TINY = ["train", "--car", "saab-93-ehb", "-n", "256", "--n-envs", "2", "--eval-freq", "0", "--save-freq", "0",
        "--quiet", "--no-tensorboard"]


def _one_line_error(capsys, *fragments: str) -> str:
    err = capsys.readouterr().err.strip()
    assert "Traceback" not in err
    assert len(err.splitlines()) == 1, err
    assert err.startswith("regen: error: "), err
    for f in fragments:
        assert f in err, err
    return err


def _refuse(*names: str):
    def refused(*a, **k):
        raise AssertionError(f"{'/'.join(names)} ran: the arguments were not checked first")

    return refused


@pytest.fixture
def no_env_built(monkeypatch):
    """train may not build an env (nor train) before its arguments are checked."""
    import agents.train as T

    monkeypatch.setattr(T, "make_venv", _refuse("make_venv"))


# ------------------------------------------------------------------------------------------------ train
@pytest.mark.parametrize(("params", "fragments"), [
    (["nosuchparam:1"], ["hyper-parameter nosuchparam = 1", "PPO", "n_steps", "residual_of"]),
    (["n_stepz:64"], ["n_stepz = 64", "did you mean n_steps?"]),
    (["seed:3"], ["seed = 3", "--seed"]),
])
def test_train_unknown_hyperparameter_is_refused_before_any_env(tmp_path, capsys, no_env_built, params, fragments):
    out = tmp_path / "run"
    assert main([*TINY, "--out", str(out), "-params", "n_steps:64", "batch_size:64", *params]) == 2
    _one_line_error(capsys, *fragments)
    assert not out.exists()


def test_train_hyperparameter_keys_follow_the_algorithm(tmp_path, capsys, no_env_built):
    # buffer_size is SAC's, not PPO's
    assert main([*TINY, "--algo", "ppo", "--out", str(tmp_path / "a"), "-params", "buffer_size:1000"]) == 2
    _one_line_error(capsys, "buffer_size = 1000", "PPO")
    assert main([*TINY, "--algo", "sac", "--out", str(tmp_path / "b"), "-params", "n_epochs:3"]) == 2
    _one_line_error(capsys, "n_epochs = 3", "SAC")


@pytest.mark.parametrize(("kwargs", "fragments"), [
    (["bogus:1"], ["env kwarg bogus = 1", "RegenBrakingVectorEnv", "control_period_s"]),
    (["control_period_s:abc"], ["control_period_s = 'abc'", "a finite number"]),
    (["seed:1"], ["seed = 1", "--seed"]),
    (["num_envs:4"], ["num_envs = 4", "--n-envs"]),
    (["oops"], ["--env-kwargs 'oops'", "key:value"]),
])
def test_train_unknown_env_kwarg_is_refused_before_any_env(tmp_path, capsys, no_env_built, kwargs, fragments):
    out = tmp_path / "run"
    assert main([*TINY, "--out", str(out), "--env-kwargs", *kwargs]) == 2
    _one_line_error(capsys, *fragments)
    assert not out.exists()


def test_train_env_kwargs_of_the_bev_id_and_a_non_mapping_are_checked(tmp_path, capsys, no_env_built):
    assert main([*TINY[:2], "bev-compact", *TINY[3:], "--out", str(tmp_path / "a"), "--env-kwargs", "cars:1"]) == 2
    _one_line_error(capsys, "cars = 1", "RegenBrakingBEV-v0", "did you mean car?")
    assert main([*TINY, "--out", str(tmp_path / "b"), "-params", "env_kwargs:5"]) == 2
    _one_line_error(capsys, "env_kwargs = 5", "mapping")


@pytest.mark.parametrize(("args", "fragment"), [
    (["--torch-threads", "0"], "torch_threads = 0 (--torch-threads)"),
    (["-n", "0"], "n_timesteps = 0 (-n/--n-timesteps)"),
    (["--n-envs", "0"], "n_envs = 0 (--n-envs)"),
    (["--eval-freq", "-1"], "eval_freq = -1 (--eval-freq)"),
    (["--save-freq", "-1"], "checkpoint_freq = -1 (--save-freq)"),
    (["--n-eval-episodes", "0"], "n_eval_episodes = 0 (--n-eval-episodes)"),
    (["--seed", "-1"], "seed = -1 (--seed)"),
])
def test_train_bad_numbers_are_refused_before_anything(tmp_path, capsys, no_env_built, args, fragment):
    out = tmp_path / "run"
    assert main([*TINY, "--out", str(out), *args]) == 2  # the later flag wins over TINY's
    _one_line_error(capsys, fragment, "expected")
    assert not out.exists()


def test_train_out_below_a_file_and_a_missing_resume_are_refused(tmp_path, capsys, no_env_built):
    f = tmp_path / "f"
    f.write_text("keep")
    assert main([*TINY, "--out", str(f / "run")]) == 2
    _one_line_error(capsys, "--out", "is a file")
    assert main([*TINY, "--out", str(tmp_path / "run"), "-i", str(tmp_path / "nope")]) == 2
    _one_line_error(capsys, "nope")
    assert not (tmp_path / "run").exists() and f.read_text() == "keep"


def test_shipped_hyperparameters_and_zoo_commands_pass_the_checks():
    """The checks refuse nothing the project itself uses: every YAML entry, every zoo model's train_command."""
    import argparse

    import yaml

    from agents.runfiles import ALGOS
    from agents.train import (
        ENV_IDS,
        HYPERPARAMS_DIR,
        add_train_arguments,
        check_env_kwargs,
        check_hyperparams,
        env_kwargs_of,
        load_hyperparams,
        parse_overrides,
    )

    for algo in ALGOS:
        for env_id in yaml.safe_load((HYPERPARAMS_DIR / f"{algo}.yml").read_text()):
            hp = load_hyperparams(algo, env_id)
            check_hyperparams(algo, hp)
            check_env_kwargs(env_id, env_kwargs_of(hp))
    import json

    metas = sorted((ROOT / "agents" / "zoo").glob("*/meta.json"))
    assert metas
    for m in metas:
        cmd = json.loads(m.read_text())["train_command"]
        a = add_train_arguments(argparse.ArgumentParser()).parse_args(shlex.split(cmd)[2:])
        env_id = a.env or ENV_IDS[a.car]
        hp = load_hyperparams(a.algo, env_id, parse_overrides(a.params))
        check_hyperparams(a.algo, hp)
        check_env_kwargs(env_id, {**env_kwargs_of(hp), **parse_overrides(a.env_kwargs, "--env-kwargs")})


def test_train_tiny_run_with_valid_params_and_env_kwargs_still_trains(tmp_path, capsys):
    out = tmp_path / "run"
    assert main([*TINY, "--out", str(out), "-params", "n_steps:64", "batch_size:64", "learning_rate:lin_3e-4",
                 "--env-kwargs", "control_period_s:0.1", "reward_weights:{energy_per_kj: 2}",
                 "--torch-threads", "1"]) == 0
    assert (out / "model.zip").exists()


# ------------------------------------------------------------------------------------------------ pareto
@pytest.fixture
def no_pareto_run(monkeypatch):
    import agents.pareto as P

    monkeypatch.setattr(P, "run_pareto", _refuse("run_pareto"))


@pytest.mark.parametrize(("args", "fragments"), [
    (["--gains", "abc"], ["--gains 'abc'", "'abc' is not a number"]),
    (["--coast-decels", "0.2,x"], ["--coast-decels '0.2,x'", "'x' is not a number"]),
    (["--weights", "1,-1"], ["--weights '1,-1'", "-1.0", ">= 0"]),
    (["--workers", "0"], ["--workers 0", ">= 1"]),
    (["--energy-metric", "feel_deviation_mps2"], ["--energy-metric 'feel_deviation_mps2'", "higher-is-better",
                                                  "energy_saved_share"]),
    (["--energy-metric", "valid"], ["--energy-metric 'valid'", "higher-is-better"]),
    (["--energy-metric", "nosuch"], ["--energy-metric 'nosuch'"]),
    (["--feel-metric", "energy_saved_share"], ["--feel-metric 'energy_saved_share'", "lower-is-better"]),
    (["--seed", "-2"], ["--seed -2"]),
])
def test_pareto_bad_arguments_are_refused_before_the_sweep(tmp_path, capsys, no_pareto_run, args, fragments):
    assert main(["pareto", "--out", str(tmp_path / "p"), *args]) == 2
    _one_line_error(capsys, *fragments)
    assert not (tmp_path / "p").exists()


def test_pareto_out_that_is_a_file_is_refused_first(tmp_path, capsys, no_pareto_run):
    f = tmp_path / "f"
    f.write_text("")
    assert main(["pareto", "--out", str(f), "--weights", ""]) == 2
    _one_line_error(capsys, "--out", "is a file")


def test_pareto_default_metrics_pass_the_checks(tmp_path, capsys, monkeypatch):
    import agents.pareto as P

    seen = {}

    def stub(**kw):
        seen.update(kw)
        raise ValueError("stub reached")

    monkeypatch.setattr(P, "run_pareto", stub)
    assert main(["pareto", "--out", str(tmp_path), "--energy-metric", "recovered_share",
                 "--feel-metric", "jerk_rms", "--gains", "0.1, 0.2,", "--weights", ""]) == 2
    _one_line_error(capsys, "stub reached")
    assert seen["gains"] == [0.1, 0.2] and seen["weights"] == [] and seen["energy_metric"] == "recovered_share"
    assert seen["conditions"] is True  # a folder of logs in its logged conditions unless asked otherwise
    assert main(["pareto", "--out", str(tmp_path)]) == 2  # the defaults
    _one_line_error(capsys, "stub reached")
    assert main(["pareto", "--out", str(tmp_path), "--conditions", "preset"]) == 2
    _one_line_error(capsys, "stub reached")
    assert seen["conditions"] is False


# ------------------------------------------------------------------------------------------------ zoo
@pytest.mark.parametrize(("flag", "value"), [("--select", ""), ("--select", " , "), ("--publish", "")])
def test_zoo_empty_select_or_publish_is_an_error(capsys, monkeypatch, flag, value):
    import agents.modelzoo as Z

    monkeypatch.setattr(Z, "zoo_entries", _refuse("the zoo listing"))
    assert main(["zoo", flag, value]) == 2
    _one_line_error(capsys, f"{flag} {value!r}", "names no run directory")


# ------------------------------------------------------------------------------------------------ sil
@pytest.fixture
def no_sil_run(monkeypatch):
    import hardware.faults as F
    import hardware.sil as S

    monkeypatch.setattr(S, "run_sil", _refuse("run_sil"))
    monkeypatch.setattr(F, "run_fault", _refuse("run_fault"))


@pytest.mark.parametrize("duration", ["nan", "inf", "-1", "0", "0.001"])
def test_sil_bad_duration_is_refused(tmp_path, capsys, no_sil_run, duration):
    out = tmp_path / "sil"
    assert main(["sil", "--duration", duration, "--out", str(out), "--quiet"]) == 2
    _one_line_error(capsys, f"--duration {float(duration):g}", "seconds > 0")
    assert not out.exists()


def test_sil_bad_seed_is_refused(tmp_path, capsys, no_sil_run):
    assert main(["sil", "--seed", "-1", "--duration", "1", "--out", str(tmp_path), "--quiet"]) == 2
    _one_line_error(capsys, "--seed -1")


def test_sil_out_that_is_a_file_is_refused_before_the_run(tmp_path, capsys, no_sil_run):
    f = tmp_path / "f"
    f.write_text("keep")
    assert main(["sil", "--duration", "1", "--out", str(f), "--quiet"]) == 2
    _one_line_error(capsys, f"--out {f}", "is a file")
    assert main(["sil", "--duration", "1", "--out", str(f / "below"), "--quiet"]) == 2
    _one_line_error(capsys, f"--out {f / 'below'}", "is a file")
    (tmp_path / "runs").mkdir()
    (tmp_path / "runs" / "coast").write_text("")  # the second policy's own folder is a file
    assert main(["sil", "--duration", "1", "--policy", "no-regen,coast", "--out", str(tmp_path / "runs"),
                 "--quiet"]) == 2
    _one_line_error(capsys, "coast", "is a file")
    assert f.read_text() == "keep"


# ------------------------------------------------------------------------------------------------ deploy
@pytest.fixture
def no_bus(monkeypatch):
    """Opening the bus is where deploy's work starts: the stub refuses, as a missing interface would."""
    import can

    def bus(*a, **k):
        raise can.CanError("stub bus")

    monkeypatch.setattr(can, "Bus", bus)


def _deploy(tmp_path, *args: str) -> list[str]:
    return ["deploy", "--policy", "proportional-0.4", "--interface", "virtual", "--dry-run",
            "--out", str(tmp_path / "dep"), *args]


def _not_allowed_cpu() -> int:
    try:
        return max(os.sched_getaffinity(0)) + 1
    except AttributeError:
        return os.cpu_count() or 1


@pytest.mark.parametrize(("args", "fragment"), [
    (["--duration", "nan"], "--duration nan"),
    (["--duration", "-3"], "--duration -3"),
    (["--duration", "0"], "--duration 0"),
    (["--bitrate", "-5"], "--bitrate -5"),
    (["--bitrate", "0"], "--bitrate 0"),
    (["--bitrate", "5000000"], "--bitrate 5000000"),
    (["--priority", "500"], "--priority 500"),
    (["--priority", "0"], "--priority 0"),
    (["--cpu", "-1"], "--cpu -1"),
    (["--cpu", str(_not_allowed_cpu())], f"--cpu {_not_allowed_cpu()}"),
])
def test_deploy_bad_numbers_are_refused_before_the_bus_opens(tmp_path, capsys, no_bus, args, fragment):
    assert main(_deploy(tmp_path, *args)) == 2
    err = _one_line_error(capsys, fragment, "expected")
    assert "stub bus" not in err
    assert not (tmp_path / "dep").exists()


def test_deploy_out_that_is_a_file_is_refused(tmp_path, capsys, no_bus):
    f = tmp_path / "dep"
    f.write_text("")
    assert main(_deploy(tmp_path, "--duration", "1")) == 2
    _one_line_error(capsys, f"--out {f}", "is a file")


def test_deploy_good_numbers_pass_the_checks(tmp_path, capsys, no_bus):
    cpu = min(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else 0
    assert main(_deploy(tmp_path, "--duration", "0.5", "--bitrate", "1000000", "--priority", "99",
                        "--cpu", str(cpu))) == 2
    _one_line_error(capsys, "cannot open the bus", "stub bus")  # past the checks, at the bus
    assert main(_deploy(tmp_path, "--bitrate", "125000", "--priority", "1")) == 2  # no --duration: Ctrl-C
    _one_line_error(capsys, "stub bus")


# ------------------------------------------------------------------------------------------------ calibrate
@pytest.fixture
def no_calibration(monkeypatch):
    import vehicle.identify.pipeline as Pl
    import vehicle.logs as L

    monkeypatch.setattr(L, "read_logs_report", _refuse("read_logs_report"))
    monkeypatch.setattr(Pl, "calibrate_stages", _refuse("calibrate_stages"))


def test_calibrate_out_that_is_a_file_is_refused_before_the_calibration(tmp_path, capsys, no_calibration):
    f = tmp_path / "report"
    f.write_text("keep")
    log = ROOT / "tests" / "data" / "bmw_i3_excerpt.csv"
    assert main(["calibrate", "--log", str(log), "--format", "bmw-i3", "--out", str(f), "--json"]) == 2
    _one_line_error(capsys, f"--out {f}", "is a file")
    assert main(["calibrate", "--log", str(log), "--format", "bmw-i3", "--out", str(f / "sub"), "--json"]) == 2
    _one_line_error(capsys, f"--out {f / 'sub'}", "cannot be created")
    assert f.read_text() == "keep"


def test_calibrate_too_few_folds_is_refused_first(tmp_path, capsys, no_calibration):
    log = ROOT / "tests" / "data" / "bmw_i3_excerpt.csv"
    assert main(["calibrate", "--log", str(log), "--folds", "1", "--out", str(tmp_path / "c"), "--json"]) == 2
    _one_line_error(capsys, "--folds 1", "at least 2")
