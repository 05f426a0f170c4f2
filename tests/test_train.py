"""`regen train`: hyper-parameter files, a tiny run of each algorithm, resume, and trained models as policies."""

from __future__ import annotations

import json
import shutil
import tempfile
from pathlib import Path

import numpy as np
import pytest
import yaml

from agents.baselines import BrakingOnly
from agents.registry import make_policy
from agents.runfiles import ALGOS, find_model_files
from agents.train import HYPERPARAMS_DIR, algo_kwargs, load_hyperparams, parse_overrides
from agents.train import train as train_run
from regen_env.envs import RegenBrakingVectorEnv
from regen_env.sb3 import from_symmetric, to_symmetric
from regen_env.scenarios import HELD_OUT_CYCLES, evaluation_suite, training_pool

TINY_PPO = {"n_steps": 32, "batch_size": 64, "n_epochs": 1}


@pytest.mark.parametrize("algo", ALGOS)
def test_every_yaml_has_both_envs_and_builds_its_arguments(algo):
    table = yaml.safe_load((HYPERPARAMS_DIR / f"{algo}.yml").read_text())
    assert {"RegenBraking-v0", "RegenBrakingBEV-v0"} <= set(table)
    hp = load_hyperparams(algo, "RegenBraking-v0")
    assert hp["policy"] == "MlpPolicy" and float(hp["n_timesteps"]) > 0 and hp["normalize"]
    kw = algo_kwargs(algo, hp, n_actions=1)
    assert isinstance(kw["policy_kwargs"], dict)  # rl-zoo3's "dict(...)" string, evaluated
    assert not {"n_timesteps", "policy", "n_envs", "normalize"} & set(kw)
    if algo == "ppo":  # "lin_3e-4": a schedule from 3e-4 at the start to 0 at the end
        assert kw["learning_rate"](1.0) == pytest.approx(3e-4) and kw["learning_rate"](0.0) == pytest.approx(0.0)


def test_params_overrides_as_rl_zoo3():
    o = parse_overrides(["learning_rate:1e-4", "n_steps:256", "policy_kwargs:dict(net_arch=[32, 32])",
                         "use_sde:true"])
    assert o == {"learning_rate": 1e-4, "n_steps": 256, "policy_kwargs": "dict(net_arch=[32, 32])", "use_sde": True}
    hp = load_hyperparams("ppo", "RegenBraking-v0", o)
    assert hp["n_steps"] == 256 and algo_kwargs("ppo", hp, 1)["policy_kwargs"] == {"net_arch": [32, 32]}
    with pytest.raises(ValueError, match="key:value"):
        parse_overrides(["learning_rate=1e-4"])
    with pytest.raises(ValueError, match="no entry"):
        load_hyperparams("ppo", "CartPole-v1")
    with pytest.raises(ValueError, match="algo"):
        load_hyperparams("a2c", "RegenBraking-v0")
    with pytest.raises(ValueError, match="policy_kwargs"):
        algo_kwargs("ppo", {"policy_kwargs": "dict(net_arch=[64"}, 1)


def test_training_pool_holds_out_whole_cycles():
    sources = {d.scenario.meta.get("source", "") for d in training_pool(0)}
    for name in HELD_OUT_CYCLES:
        assert not any(name in s for s in sources), (name, sources)
    assert any("wltc" in s for s in sources)
    driving = evaluation_suite("train-driving")
    pool = training_pool(0)
    assert [d.scenario.name for d in driving] == [d.scenario.name for d in pool[:24]]  # the same windows ...
    assert len(pool) > len(driving) == 24  # ... without the manoeuvres
    assert not any("panic" in d.scenario.name or "stop" in d.scenario.name for d in driving)
    flat = evaluation_suite("train-flat")
    assert [d.scenario.name for d in flat[:24]] == [d.scenario.name for d in pool[:24]]  # the default draws ...
    assert all(np.all(d.scenario.grade == 0.0) for d in flat[24:48])  # ... then each window on a flat road
    for graded, level in zip(flat[:24], flat[24:48], strict=True):
        np.testing.assert_array_equal(graded.scenario.target_speed_mps, level.scenario.target_speed_mps)
    assert any(np.any(d.scenario.grade != 0.0) for d in pool[:24]) and len(flat) == len(pool) + 24


def test_held_out_drives_are_found_however_they_were_loaded(tmp_path):
    """Model selection must never see the held-out drives: by name, as the shipped files (TSDC under its file
    stem), as a renamed copy of a held-out cycle, or as BMW i3 logs; the training cycles and the pool pass."""
    from agents.pareto import load_drives
    from regen_env.scenarios import Drive, held_out_drives, refuse_held_out, window
    from vehicle import cycles

    shipped, _ = load_drives(cycles.DATA_DIR)
    assert held_out_drives(shipped) == sorted(Path(cycles.SHIPPED[c]).stem for c in HELD_OUT_CYCLES)
    copy = tmp_path / "my_highway.csv"
    shutil.copy(cycles.DATA_DIR / cycles.SHIPPED["hwfet"], copy)
    assert held_out_drives(load_drives(copy)[0]) == ["my_highway"]
    i3, _ = load_drives(Path(__file__).parent / "data" / "bmw_i3_excerpt.csv")
    assert held_out_drives(i3) == ["bmw_i3_excerpt"]
    assert held_out_drives(training_pool(0)) == [] == held_out_drives(evaluation_suite("train-flat-driving"))
    cut = Drive(window(cycles.load_cycle("us06"), 0.0, 100.0))
    assert held_out_drives([cut]) == [cut.scenario.name]
    with pytest.raises(ValueError, match=r"held-out drives \['bmw_i3_excerpt'\].*BMW i3"):
        refuse_held_out(i3, "--suite")


def test_symmetric_action_map_is_affine_and_inverse():
    low, high = np.zeros(2), np.array([1.0, 2.0])
    a = np.array([[-1.0, 1.0], [0.0, 0.5], [-3.0, 3.0]])
    b = from_symmetric(a, low, high)
    np.testing.assert_allclose(b, [[0.0, 2.0], [0.5, 1.5], [0.0, 2.0]])  # clipped outside [-1, 1]
    np.testing.assert_allclose(to_symmetric(b[:2], low, high), a[:2])


@pytest.fixture(scope="module")
def ppo_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("ppo")
    res = train_run("RegenBraking-v0", "ppo", n_timesteps=256, seed=3, n_envs=4, hyperparams=TINY_PPO, out=out,
                    eval_freq=128, n_eval_episodes=2, checkpoint_freq=128, progress=False)
    return res


def test_train_writes_model_normalisation_meta_logs_checkpoints_and_curve(ppo_run):
    out = ppo_run.out_dir
    for f in ("model.zip", "vecnormalize.pkl", "meta.json", "evaluations.npz", "curve.png"):
        assert (out / f).is_file(), f
    assert sorted(p.name for p in (out / "checkpoints").iterdir()) == [
        "meta.json", "model_128_steps.zip", "model_256_steps.zip", "model_vecnormalize_128_steps.pkl",
        "model_vecnormalize_256_steps.pkl"]
    assert list((out / "tb").rglob("events.out.tfevents.*"))
    meta = json.loads((out / "meta.json").read_text())
    assert meta["algo"] == "ppo" and meta["car"] == "saab-93-ehb" and meta["n_timesteps"] == 256
    assert meta["n_envs"] == 4 and meta["seed"] == 3 and meta["normalize"]
    assert all(name.split("[")[0] in HELD_OUT_CYCLES for name in meta["held_out_eval_drives"])
    ev = np.load(out / "evaluations.npz")
    assert ev["timesteps"].tolist() == [128, 256] and ev["results"].shape == (2, 2)
    assert np.all(np.isfinite(ev["results"]))
    assert not (out / "best").exists()  # a best_model would be chosen on the held-out windows
    assert (out / "model.zip").stat().st_size < 1_000_000


def test_resume_continues_from_a_checkpoint_with_its_normalisation(ppo_run, tmp_path):
    ck = ppo_run.out_dir / "checkpoints" / "model_128_steps.zip"
    model_zip, vn = find_model_files(ck)
    assert vn is not None and vn.name == "model_vecnormalize_128_steps.pkl"
    res = train_run("RegenBraking-v0", "ppo", n_timesteps=128, seed=3, n_envs=4, hyperparams=TINY_PPO,
                    out=tmp_path, eval_freq=0, checkpoint_freq=0, resume=ck, progress=False, tensorboard=False)
    assert res.meta["n_timesteps"] == 256 and res.meta["trained_timesteps_this_run"] == 128
    assert res.meta["resumed_from"] == str(ck)


def test_train_refuses_to_overwrite_a_trained_run_and_leaves_nothing_in_the_temp_dir(ppo_run, tmp_path,
                                                                                       monkeypatch):
    before = (ppo_run.out_dir / "model.zip").read_bytes()
    with pytest.raises(ValueError, match="already holds a trained model .*--overwrite"):
        train_run("RegenBraking-v0", "ppo", n_timesteps=8, out=ppo_run.out_dir, progress=False)
    assert (ppo_run.out_dir / "model.zip").read_bytes() == before  # refused before anything was written
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(tmp))
    monkeypatch.delenv("SB3_LOGDIR", raising=False)
    out = tmp_path / "run"
    for overwrite in (False, True):  # the second run replaces the first only when asked
        train_run("RegenBraking-v0", "ppo", n_timesteps=64, seed=1, n_envs=4, hyperparams=TINY_PPO, out=out,
                  eval_freq=0, checkpoint_freq=0, progress=False, tensorboard=False, overwrite=overwrite)
        if not overwrite:  # what the replaced run left must not pass for the new run's
            (out / "curve.png").write_text("old")
            (out / "checkpoints").mkdir()
    assert (out / "model.zip").is_file() and not (out / "tb").exists()
    assert not (out / "curve.png").exists() and not (out / "checkpoints").exists()
    assert list(tmp.iterdir()) == []  # SB3's default logger made an SB3-<date> folder there per run
    with pytest.raises(ValueError, match="already holds a trained model"):  # continuing another run into it
        train_run("RegenBraking-v0", "ppo", n_timesteps=8, out=out, resume=ppo_run.out_dir, progress=False)


def test_trained_model_is_a_policy_with_its_normalisation_inside(ppo_run):
    pol = make_policy(f"sb3:{ppo_run.out_dir}")
    env = RegenBrakingVectorEnv(num_envs=3, seed=1)
    pol.bind(env.control_spec, 3)
    pol.reset()
    obs, _ = env.reset(seed=2)
    for _ in range(5):
        a = pol.act(obs)
        assert a.shape == (3, 1) and a.dtype == np.float64 and np.all((a >= 0) & (a <= 1))
        # the same as the model on VecNormalize's observation, its [-1, 1] action mapped onto [0, 1]
        raw, _ = pol.model.predict(pol.normalizer.normalize_obs(obs.astype(np.float32)), deterministic=True)
        np.testing.assert_allclose(a, (np.clip(raw, -1, 1) + 1) / 2, atol=1e-6)
        obs, *_ = env.step(a)
    # normalisation is applied: raw observations differ from normalised ones by orders of magnitude
    assert np.abs(pol.normalize(obs)).max() <= pol.normalizer.clip_obs
    assert not np.allclose(pol.normalize(obs), obs)


def test_wrapper_suffixes_apply_to_trained_models_and_a_path_may_hold_a_plus(ppo_run, tmp_path):
    plus = tmp_path / "run+seed1"
    shutil.copytree(ppo_run.out_dir, plus)
    env = RegenBrakingVectorEnv(num_envs=2, seed=1)
    obs, _ = env.reset(seed=2)
    obs[0, env.control_spec.index("brake_pedal_travel_m")] = 0.0
    obs[1, env.control_spec.index("brake_pedal_travel_m")] = 0.05
    inner = make_policy(f"sb3:{plus}")  # "+seed1" is no wrapper: it stays in the path
    wrapped = make_policy(f"sb3:{plus}+braking-only")
    assert isinstance(wrapped, BrakingOnly) and wrapped.name == f"sb3:{plus}+braking-only"
    a, b = (p.bind(env.control_spec, 2).act(obs) for p in (inner, wrapped))
    assert b[0, 0] == 0.0 and b[1, 0] == a[1, 0]
    with pytest.raises(ValueError, match=r"'.*/nope': no nope.zip there"):  # the path without the suffix
        make_policy(f"sb3:{tmp_path}/nope+braking-only")


def test_trained_policy_refuses_another_env_and_bad_names(ppo_run, tmp_path):
    pol = make_policy(f"sb3:{ppo_run.out_dir / 'model.zip'}")
    two = RegenBrakingVectorEnv(num_envs=1, layout="fwd2")
    with pytest.raises(ValueError, match="observations"):
        pol.bind(two.control_spec, 1)
    bev = RegenBrakingVectorEnv(num_envs=1, car="bev-compact")  # the same observations, another car's torques
    assert bev.control_spec.observation_names == pol.bind(RegenBrakingVectorEnv(num_envs=1).control_spec,
                                                          1).spec.observation_names
    with pytest.raises(ValueError, match="trained on the car 'saab-93-ehb', bound to 'bev-compact'"):
        pol.bind(bev.control_spec, 1)
    with pytest.raises(ValueError, match="no model.zip"):
        make_policy(f"sb3:{tmp_path}")
    with pytest.raises(ValueError, match="zoo model 'nope' is not shipped"):
        make_policy("zoo:nope")
    with pytest.raises(ValueError, match="is a file"):
        train_run("RegenBraking-v0", "ppo", n_timesteps=8, out=ppo_run.out_dir / "meta.json", progress=False)


@pytest.mark.parametrize("algo", ["sac", "td3", "tqc"])
def test_off_policy_algorithms_train_and_act(algo, tmp_path):
    res = train_run("RegenBrakingBEV-v0", algo, n_timesteps=48, seed=0, n_envs=2,
                    hyperparams={"learning_starts": 16, "batch_size": 16, "buffer_size": 1000}, out=tmp_path,
                    eval_freq=0, checkpoint_freq=0, progress=False, tensorboard=False)
    assert res.meta["algo"] == algo and res.meta["car"] == "bev-compact"
    pol = make_policy(f"sb3:{tmp_path}")
    assert pol.algo == algo
    env = RegenBrakingVectorEnv(num_envs=2, car="bev-compact")
    obs, _ = env.reset(seed=0)
    a = pol.bind(env.control_spec, 2).act(obs)
    assert a.shape == (2, 1) and np.all((a >= 0) & (a <= 1))
    # act's direct forward gives what model.predict gives (tanh-squashed actors: unscaled), mapped onto [0, 1]
    for _ in range(3):
        raw, _ = pol.model.predict(pol.normalize(obs), deterministic=True)
        np.testing.assert_allclose(pol.act(obs), (np.clip(raw, -1, 1) + 1) / 2, atol=1e-6)
        obs, *_ = env.step(a)


def test_readme_training_snippet_updates_before_it_ends():
    """The README's PPO snippet collects at most its learn() budget before each update (SB3's default
    n_steps=2048 at 1024 envs collected 2 M steps before the first one and looked hung)."""
    import re
    from pathlib import Path

    text = (Path(__file__).parents[1] / "README.md").read_text()
    n_envs = int(re.search(r'make_vec\("RegenBraking-v0", num_envs=(\d+)', text).group(1))
    line = next(ln for ln in text.splitlines() if 'PPO("MlpPolicy", SB3VecEnv(vec)' in ln)
    n_steps = int(re.search(r"n_steps=(\d+)", line).group(1))
    total = int(re.search(r"learn\(([\d_]+)\)", line).group(1).replace("_", ""))
    assert total // (n_envs * n_steps) >= 2 and total <= 20_000  # updates, and well under a minute of steps


def test_train_cli_misuse_is_one_line_and_exit_2(tmp_path, capsys):
    from regen.cli import main

    assert main(["train", "--n-timesteps", "0", "--out", str(tmp_path / "a"), "--quiet"]) == 2
    assert "n_timesteps = 0" in capsys.readouterr().err
    (tmp_path / "f").write_text("x")
    assert main(["train", "--n-timesteps", "8", "--out", str(tmp_path / "f"), "--quiet"]) == 2
    assert "is a file" in capsys.readouterr().err
    assert main(["train", "--car", "tesla", "--quiet"]) == 2
    assert main(["train", "-params", "oops", "--out", str(tmp_path / "b"), "--quiet"]) == 2


@pytest.mark.parametrize("algo", ALGOS)
def test_initial_action_starts_every_algorithm_at_that_share_of_peak_regen(algo):
    """`initial_action` moves a fresh model's deterministic action from the symmetric box's 0 (half of peak
    regen, the start that braked the thesis car against its driver) to the asked share, in every state."""
    from agents.train import algo_class, make_venv, set_initial_action

    venv = make_venv("RegenBrakingBEV-v0", 4, seed=3)
    hp = load_hyperparams(algo, "RegenBrakingBEV-v0", {} if algo == "ppo" else {"buffer_size": 1000})
    model = algo_class(algo)("MlpPolicy", venv, seed=0, device="cpu", **algo_kwargs(algo, hp, 1))
    obs = np.random.default_rng(11).normal(0.0, 3.0, size=(64, venv.observation_space.shape[0]))
    before = (model.predict(obs, deterministic=True)[0] + 1.0) / 2.0
    set_initial_action(model, 0.1)
    after = (model.predict(obs, deterministic=True)[0] + 1.0) / 2.0
    assert np.max(np.abs(after - 0.1)) < 0.03
    assert np.max(np.abs(before - 0.1)) > 0.2  # the default start is far from it (about 0.5)
    with pytest.raises(ValueError, match=r"initial_action = 1.5: expected a fraction of peak regen torque"):
        set_initial_action(model, 1.5)
    venv.close()


def test_a_residual_run_drives_as_its_base_at_residual_zero_and_deploys_the_same_composition(tmp_path):
    """`residual_of`: the model's action is a residual on a baseline's. A zero residual drives exactly as
    the baseline does through the plain env; +-1 moves the request by the scale, clipped to [0, 1]; the
    saved model, run as a policy, composes its base and its residual as the training env did."""
    from agents.baselines import ProportionalRegen
    from agents.runfiles import residual_action
    from agents.train import make_venv, residual_spec
    from agents.trained import TrainedPolicy

    res_env = make_venv("RegenBrakingBEV-v0", 4, seed=3, residual=("proportional-0.2", 0.5, "add"))
    plain = make_venv("RegenBrakingBEV-v0", 4, seed=3)
    base = ProportionalRegen(0.2).bind(plain.venv.vector_env.unwrapped.core.spec, 4)
    obs_r, obs_p = res_env.reset(), plain.reset()
    base.reset()
    braked = 0.0
    for _ in range(300):
        a = base.act(obs_p)
        braked = max(braked, float(a.max()))
        obs_p, _, done_p, _ = plain.step(to_symmetric(a, 0.0, 1.0))
        obs_r, _, done_r, _ = res_env.step(np.zeros((4, 1)))
        np.testing.assert_array_equal(obs_r, obs_p)
        np.testing.assert_array_equal(done_r, done_p)
    assert braked > 0.0  # the stretch holds braking: the base acted
    np.testing.assert_allclose(residual_action(np.array([[0.1], [0.9]]), np.array([[1.0], [-3.0]]), 0.5),
                               [[0.6], [0.4]])
    assert residual_action(np.array([[0.9]]), np.array([[1.0]]), 0.5)[0, 0] == 1.0
    res_env.close(), plain.close()
    with pytest.raises(ValueError, match="residual_scale"):
        residual_spec({"residual_of": "proportional-0.2", "residual_scale": 2.0})
    with pytest.raises(ValueError, match="no-such"):
        residual_spec({"residual_of": "no-such"})
    with pytest.raises(ValueError, match="residual_mode"):
        residual_spec({"residual_of": "proportional-0.2", "residual_mode": "times"})

    run = train_run("RegenBrakingBEV-v0", "ppo", 128, 3, 4, {**TINY_PPO, "residual_of": "proportional-0.2"},
                    tmp_path / "res", eval_freq=0, checkpoint_freq=64, progress=False, tensorboard=False)
    pol = TrainedPolicy(run.out_dir)
    assert pol.residual == ("proportional-0.2", 0.5, "add")
    # a checkpoint acts as a residual too: the run's meta lies beside its checkpoints from the start
    assert TrainedPolicy(run.out_dir / "checkpoints" / "model_64_steps.zip").residual == pol.residual
    env = RegenBrakingVectorEnv(num_envs=2, car="bev-compact", control_period_s=pol.meta["control_period_s"])
    obs, _ = env.reset(seed=0)
    pol.bind(env.control_spec, 2)
    ref = ProportionalRegen(0.2).bind(env.control_spec, 2)
    for _ in range(20):
        model_a = pol.model.predict(pol.normalize(obs), deterministic=True)[0]
        np.testing.assert_allclose(pol.act(obs), residual_action(ref.act(obs), model_a, 0.5), atol=1e-6)
        obs, *_ = env.step(pol.act(obs))


def test_a_gain_residual_rescales_its_base_and_adds_no_regen_where_the_base_asks_none(tmp_path):
    """`residual_mode: gain`: a = b (1 + scale r), so on proportional-0.4 at scale 1 the learned residual
    schedules the proportional gain between 0 and 0.8 and, where the driver's friction brakes do not act (the
    base asks for 0), adds nothing whatever the model outputs; the deployed policy composes it the same way."""
    from agents.baselines import ProportionalRegen
    from agents.runfiles import residual_action
    from agents.trained import TrainedPolicy

    b = np.array([[0.0], [0.2], [0.2], [0.2], [0.7]])
    np.testing.assert_allclose(residual_action(b, np.array([[1.0], [1.0], [-1.0], [0.5], [1.0]]), 1.0, "gain"),
                               [[0.0], [0.4], [0.0], [0.3], [1.0]])
    with pytest.raises(ValueError, match="residual mode"):
        residual_action(b, np.zeros_like(b), 1.0, "times")
    run = train_run("RegenBrakingBEV-v0", "ppo", 128, 3, 4,
                    {**TINY_PPO, "residual_of": "proportional-0.4", "residual_scale": 1.0, "residual_mode": "gain"},
                    tmp_path / "gain", eval_freq=0, checkpoint_freq=0, progress=False, tensorboard=False)
    pol = TrainedPolicy(run.out_dir)
    assert pol.residual == ("proportional-0.4", 1.0, "gain")
    env = RegenBrakingVectorEnv(num_envs=2, car="bev-compact", control_period_s=pol.meta["control_period_s"])
    obs, _ = env.reset(seed=0)
    pol.bind(env.control_spec, 2)
    ref = ProportionalRegen(0.4).bind(env.control_spec, 2)
    asked = idle = 0
    for _ in range(400):
        model_a = pol.model.predict(pol.normalize(obs), deterministic=True)[0]
        base_a = ref.act(obs)
        a = pol.act(obs)
        np.testing.assert_allclose(a, residual_action(base_a, model_a, 1.0, "gain"), atol=1e-6)
        assert np.all(a[base_a == 0.0] == 0.0)
        idle, asked = idle + int(np.sum(base_a == 0.0)), asked + int(np.sum(base_a > 0.0))
        obs, *_ = env.step(a)
    assert idle > 0 and asked > 0  # the stretch holds both: the driver braking and not


def test_a_rear_capped_residual_trains_and_deploys_under_the_same_cap(tmp_path):
    """`rear_cap`: the residual's composed action passes RearAdhesionLimit, in the training env and in the
    deployed model alike. At residual 0 the training env drives exactly as "speed-gain-0.2+rear-cap" does in
    the plain env (the cap's per-env memory reset with the episodes); the saved model acts as
    cap(residual_action(base, model)), and the cap cuts the request where the bare composition asks more."""
    from agents.baselines import RearAdhesionLimit, SpeedGainRegen
    from agents.runfiles import rear_cap_spec, residual_action
    from agents.train import make_venv
    from agents.trained import TrainedPolicy

    res_env = make_venv("RegenBrakingBEV-v0", 4, seed=5, residual=("speed-gain-0.2", 0.25, "gain"),
                        rear_cap=(0.08, 0.0))
    plain = make_venv("RegenBrakingBEV-v0", 4, seed=5)
    base = make_policy("speed-gain-0.2+rear-cap").bind(plain.venv.vector_env.unwrapped.core.spec, 4)
    obs_r, obs_p = res_env.reset(), plain.reset()
    base.reset()
    for _ in range(300):
        obs_p, _, done_p, _ = plain.step(to_symmetric(base.act(obs_p), 0.0, 1.0))
        if np.any(done_p):
            base.reset(np.asarray(done_p, dtype=bool))
        obs_r, _, done_r, _ = res_env.step(np.zeros((4, 1)))
        np.testing.assert_array_equal(obs_r, obs_p)
    res_env.close(), plain.close()
    with pytest.raises(ValueError, match="needs residual_of"):
        rear_cap_spec({"rear_cap": 0.08})
    with pytest.raises(ValueError, match="rear_cap"):
        rear_cap_spec({"residual_of": "speed-gain-0.2", "rear_cap": 1.5})
    with pytest.raises(ValueError, match="needs rear_cap"):
        rear_cap_spec({"residual_of": "speed-gain-0.2", "rear_cap_floor_gain": 0.35})
    with pytest.raises(ValueError, match="rear_cap_floor_gain"):
        rear_cap_spec({"residual_of": "speed-gain-0.2", "rear_cap": 0.08, "rear_cap_floor_gain": -1.0})
    hp_floor = {"residual_of": "speed-gain-0.2", "rear_cap": 0.08, "rear_cap_floor_gain": 0.35}
    assert rear_cap_spec(hp_floor) == (0.08, 0.35)

    hp = {**TINY_PPO, "residual_of": "speed-gain-0.2", "residual_scale": 0.25, "residual_mode": "gain",
          "rear_cap": 0.08}
    run = train_run("RegenBrakingBEV-v0", "ppo", 128, 3, 4, hp, tmp_path / "cap", eval_freq=0, checkpoint_freq=0,
                    progress=False, tensorboard=False)
    pol = TrainedPolicy(run.out_dir)
    env = RegenBrakingVectorEnv(num_envs=2, car="bev-compact", control_period_s=pol.meta["control_period_s"])
    obs, _ = env.reset(seed=0)
    pol.bind(env.control_spec, 2)
    ref, cap = SpeedGainRegen(0.2).bind(env.control_spec, 2), RearAdhesionLimit(0.08).bind(env.control_spec, 2)
    cut = 0
    for _ in range(400):
        model_a = pol.model.predict(pol.normalize(obs), deterministic=True)[0]
        bare = residual_action(ref.act(obs), model_a, 0.25, "gain")
        a = pol.act(obs)
        np.testing.assert_allclose(a, cap.limit(obs, bare), atol=1e-6)
        cut += int(np.sum(a < bare - 1e-6))
        obs, *_ = env.step(a)
    assert cut > 0  # the stretch holds braking the cap cuts


def test_zoo_selection_ranks_seeds_by_their_own_reward_on_the_training_pool(ppo_run, tmp_path):
    """`regen zoo --select`: runs of one command ranked by the return under the command's reward weights (not
    the defaults) on the given suite; runs of different commands are refused."""
    from agents.evaluate import evaluate
    from agents.modelzoo import select_on_training_pool
    from regen_env.reward import RewardWeights
    from regen_env.scenarios import Drive, window
    from vehicle import cycles

    weights = {"decel_error_per_mps2_sq_s": 50.0, "energy_per_kj": 4.0}
    runs = [train_run("RegenBraking-v0", "ppo", n_timesteps=256, seed=s, n_envs=4, hyperparams=TINY_PPO,
                      out=tmp_path / f"s{s}", env_kwargs={"reward_weights": weights}, eval_freq=0,
                      checkpoint_freq=0, progress=False, tensorboard=False).out_dir for s in (0, 1)]
    suite = [Drive(window(cycles.load_cycle("wltc3b"), 0.0, 120.0))]
    ranked = select_on_training_pool(runs, suite)
    assert [r["rank"] for r in ranked] == [1, 2] and ranked[0]["episode_return"] >= ranked[1]["episode_return"]
    assert {r["seed"] for r in ranked} == {0, 1}
    # the command's own weights, not the defaults: the same rollouts under each give different returns
    ev = {w: evaluate([f"sb3:{d}" for d in runs], suite, "saab-93-ehb", reward_weights=rw).summary
          for w, rw in (("own", RewardWeights(**weights)), ("default", RewardWeights()))}
    own = sorted(r["episode_return"] for r in ev["own"])
    assert sorted(r["episode_return"] for r in ranked) == pytest.approx(own, rel=1e-9)
    assert sorted(r["episode_return"] for r in ev["default"]) != pytest.approx(own, rel=1e-3)
    with pytest.raises(ValueError, match="reward_weights differs"):
        select_on_training_pool([runs[0], ppo_run.out_dir], suite)
    with pytest.raises(ValueError, match="empty"):
        select_on_training_pool([], suite)


def test_selection_by_targets_ranks_runs_of_any_command_against_the_baseline_sweeps(tmp_path, capsys):
    """`regen zoo --select --by targets`: runs of different commands of one car, scored by the issue's targets
    against the baseline sweeps on a training suite. A run that drives as retarder-0.007 (a gain residual at
    0.1 % scale; between the swept 0.005 and 0.01, so none of them dominates it) saves far more than
    proportional-0.4 at a better feel and ranks first; the held-out cycles and a second car are refused."""
    from agents.pareto import select_by_targets
    from regen_env.scenarios import Drive, window
    from vehicle import cycles

    runs = [train_run("RegenBraking-v0", "ppo", 128, 0, 4, {**TINY_PPO, **hp}, tmp_path / name, eval_freq=0,
                      checkpoint_freq=0, progress=False, tensorboard=False).out_dir
            for name, hp in (("plain", {}), ("ret", {"residual_of": "retarder-0.007", "residual_scale": 0.001,
                                                     "residual_mode": "gain"}))]
    suite = [Drive(window(cycles.load_cycle("wltc3b"), 1200.0, 200.0))]
    ranked = select_by_targets(runs, suite, out=tmp_path / "sel")
    assert [r["rank"] for r in ranked] == [1, 2]
    top = ranked[0]
    assert top["run"] == str(runs[1]) and top["meets_targets"], ranked
    assert top["energy_vs_proportional-0.4"] > 0.10 and top["dominated_by_baselines"] == []
    saved = json.loads((tmp_path / "sel" / "pareto.json").read_text())
    by = {p["name"]: p for p in saved["points"]}
    assert top["energy"] == by["run:ret"]["energy"] and top["feel"] <= by["proportional-0.4"]["feel"]
    assert by["retarder-0.005"]["energy"] < top["energy"] < by["retarder-0.01"]["energy"]
    for r in ranked:  # meets_targets is these conditions, and `missed` names the ones that fail
        assert r["meets_targets"] == (r["valid"] and not r["dominated_by_baselines"]
                                      and r["safety_no_worse_than_proportional-0.4"]
                                      and r["energy_vs_proportional-0.4"] >= 0.10
                                      and r["feel"] <= by["proportional-0.4"]["feel"]) == (r["missed"] == [])
    assert "energy" in ranked[1]["missed"]  # the plain tiny run regenerates next to nothing
    with pytest.raises(ValueError, match="held-out drives"):
        select_by_targets(runs, "held-out", out=tmp_path / "sel")
    from regen.cli import main

    for by in ("targets", "return"):  # neither way of choosing may see the held-out cycles
        assert main(["zoo", "--select", ",".join(map(str, runs)), "--by", by, "--suite", "standard"]) == 2
        assert "held-out drives ['hwfet']" in capsys.readouterr().err
    bev = train_run("RegenBrakingBEV-v0", "ppo", 128, 0, 4, TINY_PPO, tmp_path / "bev", eval_freq=0,
                    checkpoint_freq=0, progress=False, tensorboard=False).out_dir
    with pytest.raises(ValueError, match="expected runs of one car"):
        select_by_targets([runs[0], bev], suite, out=tmp_path / "sel")
    with pytest.raises(ValueError, match=r"--select: \['.*nope'\] is not a run \(no meta.json; no such directory\)"):
        select_by_targets([runs[0], tmp_path / "nope"], suite, out=tmp_path / "sel")
    other = shutil.copytree(runs[0], tmp_path / "other")
    meta = json.loads((other / "meta.json").read_text())
    (other / "meta.json").write_text(json.dumps({**meta, "control_period_s": 0.1}))
    with pytest.raises(ValueError, match="expected runs of one control period"):
        select_by_targets([runs[0], other], suite, out=tmp_path / "sel")
