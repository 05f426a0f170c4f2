"""The gymnasium environments: API checkers, spaces, vector env and autoreset, energy bookkeeping, bad input."""

from __future__ import annotations

import re

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from gymnasium.vector import AutoresetMode

import regen_env  # noqa: F401  (registers the ids)
from regen_env.envs import RegenBrakingBEVEnv, RegenBrakingEnv, RegenBrakingVectorEnv
from regen_env.reward import RewardWeights
from regen_env.scenarios import Drive, Randomisation
from vehicle import cycles
from vehicle import kernels as K

IDS = ("RegenBraking-v0", "RegenBrakingBEV-v0")


@pytest.mark.parametrize("env_id", IDS)
def test_gymnasium_and_sb3_checkers_pass(env_id):
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    env = gym.make(env_id)
    gym_check_env(env.unwrapped, skip_render_check=True)
    with pytest.warns(UserWarning, match="symmetric and normalized Box action space"):
        sb3_check_env(env.unwrapped, warn=True)  # [0, 1] is the action range; SB3 only advises [-1, 1]
    env.close()


@pytest.mark.parametrize("env_id", IDS)
def test_observation_is_named_bounded_and_finite_over_an_episode(env_id):
    env = gym.make(env_id)
    names = env.unwrapped.observation_names
    for required in ("vehicle_speed_mps", "longitudinal_accel_mps2", "brake_pedal_travel_m", "brake_pedal_rate_mps",
                     "throttle", "oem_pressure_front_pa", "oem_pressure_rear_pa", "slip_rl", "soc_percent",
                     "motor0_winding_temperature_c", "motor0_regen_available_nm", "chain_disc_temperature_fl_c"):
        assert required in names
    assert env.observation_space.shape == (len(names),)
    obs, info = env.reset(seed=4)
    assert obs[names.index("vehicle_speed_mps")] == pytest.approx(
        env.unwrapped.core.plant.pool[env.unwrapped.core.plant.sc_row[0]].initial_speed_mps, abs=1e-3)
    seen = [obs]
    for _ in range(300):
        obs, r, term, trunc, info = env.step(env.action_space.sample())
        assert np.isfinite(r) and set(info) >= {"reward_energy", "reward_pedal_feel", "reward_safety", "reward_trace"}
        assert r == pytest.approx(info["reward_energy"] - info["reward_pedal_feel"] - info["reward_safety"]
                                  - info["reward_trace"])
        seen.append(obs)
        if term or trunc:
            break
    seen = np.array(seen)
    assert np.all(np.isfinite(seen))
    assert all(env.observation_space.contains(o) for o in seen)
    assert np.ptp(seen[:, names.index("vehicle_speed_mps")]) > 0.1  # the car moved


def test_registered_truncation_and_episode_end():
    env = gym.make("RegenBraking-v0", control_period_s=0.5)
    assert env.spec.max_episode_steps == regen_env.DEFAULT_MAX_EPISODE_STEPS
    # a drive shorter than the limit ends with the car at rest: terminated
    stop = [Drive(cycles.stop(v0_mps=10.0, decel_mps2=3.0, dt_s=0.1))]
    env = gym.make("RegenBraking-v0", suite=stop, control_period_s=0.1, randomisation=Randomisation.none())
    env.reset(seed=0)
    steps, term, trunc = 0, False, False
    while not (term or trunc):
        _, _, term, trunc, _ = env.step(np.zeros(1, np.float32))
        steps += 1
    assert term and not trunc
    assert steps == pytest.approx(stop[0].scenario.duration_s / 0.1, abs=1)


@pytest.mark.parametrize("env_id", IDS)
def test_make_vec_gives_the_native_vector_env_with_same_step_autoreset(env_id):
    v = gym.make_vec(env_id, num_envs=3, vectorization_mode="vector_entry_point", control_period_s=0.1)
    assert isinstance(v, RegenBrakingVectorEnv)
    assert v.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP
    obs, _ = v.reset(seed=2)
    assert obs.shape == (3, len(v.observation_names)) and v.single_action_space.shape == (v.core.n_motors,)
    obs, rew, term, trunc, info = v.step(np.full((3, v.core.n_motors), 0.3, np.float32))
    assert obs.shape == (3, v.single_observation_space.shape[0]) and rew.shape == term.shape == trunc.shape == (3,)
    assert info["reward_energy"].shape == (3,)


def test_same_step_autoreset_delivers_the_final_observation():
    kw = dict(num_envs=4, control_period_s=0.05, seed=11)
    a = np.full((4, 1), 0.4, np.float32)
    short = RegenBrakingVectorEnv(max_episode_steps=6, **kw)
    long = RegenBrakingVectorEnv(max_episode_steps=0, **kw)
    o_s, _ = short.reset(seed=5)
    o_l, _ = long.reset(seed=5)
    np.testing.assert_array_equal(o_s, o_l)
    for k in range(6):
        o_s, r_s, te_s, tr_s, info = short.step(a)
        o_l, r_l, _, _, _ = long.step(a)
        np.testing.assert_array_equal(r_s, r_l)
        if k < 5:
            assert not (te_s | tr_s).any() and "final_obs" not in info
    assert tr_s.all() and info["_final_obs"].all()
    final = np.stack(info["final_obs"])
    np.testing.assert_array_equal(final, o_l)  # the observation the episode ended on
    assert not np.allclose(final, o_s)  # ... and the returned one starts the next episode
    assert short.core.ep_steps.max() == 0 and np.all(short.core.plant.state["t"] == 0.0)
    assert info["final_info"][0]["reward_energy"] == pytest.approx(info["reward_energy"][0])


def test_seeded_reset_reproduces_the_episode_and_other_seeds_differ():
    def run(seed):
        env = gym.make("RegenBraking-v0", control_period_s=0.1)
        obs, info = env.reset(seed=seed)
        out = [obs]
        for _ in range(20):
            out.append(env.step(np.array([0.3], np.float32))[0])
        return np.array(out), info["episode_draw"]

    a, da = run(3)
    b, db = run(3)
    c, dc = run(4)
    np.testing.assert_array_equal(a, b)
    assert da == db and da != dc


def test_a_constructor_seed_repeats_the_episodes_without_a_reset_seed():
    def run(make, seed, resets=2):
        env = make(seed)
        out = []
        for _ in range(resets):  # the first reset() takes the constructor's seed, the second goes on from it
            obs = env.reset()[0]
            out.append(np.concatenate([np.ravel(obs)] + [np.ravel(env.step(env.action_space.sample() * 0 + 0.3)[0])
                                                        for _ in range(10)]))
        return np.array(out)

    for make in (lambda s: gym.make("RegenBraking-v0", control_period_s=0.1, seed=s),
                 lambda s: RegenBrakingVectorEnv(num_envs=3, control_period_s=0.1, seed=s)):
        a, b, c = run(make, 3), run(make, 3), run(make, 4)
        np.testing.assert_array_equal(a, b)
        assert not np.allclose(a[0], c[0]) and not np.allclose(a[0], a[1])


def test_randomisation_draws_within_its_ranges():
    rz = Randomisation(added_mass_kg=(100.0, 200.0), ambient_temperature_c=(0.0, 5.0),
                       disc_temperature_above_ambient_c=(50.0, 60.0), initial_soc_percent=(40.0, 45.0))
    v = RegenBrakingVectorEnv(num_envs=32, randomisation=rz)
    v.reset(seed=1)
    c = v.core
    mass0 = c.preset_mass_kg
    assert np.all((c.plant.kp["mass"] >= mass0 + 100) & (c.plant.kp["mass"] <= mass0 + 200))
    amb = c.plant.kp["ambient"]
    assert np.all((amb >= 0) & (amb <= 5)) and np.ptp(amb) > 0.5
    np.testing.assert_array_equal(c.chain.kp["ambient"], amb)
    disc = c.obs.out[:, c.observation_names.index("chain_disc_temperature_fl_c")]
    assert np.all((disc >= amb + 50 - 1e-3) & (disc <= amb + 60 + 1e-3))
    soc = c.obs.out[:, c.observation_names.index("soc_percent")]
    assert np.all((soc >= 40) & (soc <= 45))
    assert len({d["drive"] for d in c.draws}) > 5  # the pool is sampled, not one drive
    with pytest.raises(ValueError, match="added_mass_kg"):
        Randomisation(added_mass_kg=(10.0, 1.0))


@pytest.mark.parametrize("env_id", IDS)
def test_reward_energy_terms_sum_to_what_the_battery_state_holds(env_id):
    """Minus the energy term (kJ) over an episode = the energy the battery gave at its terminals, read from its
    state independently of the accounts the reward books: coulomb counting (SOC change x capacity x the mean
    OCV, the chemical energy) minus the resistive loss I^2 R, plus what the emulated motor did not give."""
    env = gym.make(env_id, control_period_s=0.05, reward_weights={"energy_per_kj": 1.0})
    env.reset(seed=7)
    core = env.unwrapped.core
    bs = core.plant.battery if core.setup.is_bev else core.chain.battery_state
    soc0 = float(bs["soc_percent"][0])
    loss0 = float(bs["resistive_loss_j"][0])
    total = 0.0
    for _ in range(600):
        _, _, term, trunc, info = env.step(np.array([0.5], np.float32))
        total += info["reward_energy"]
        if term or trunc:
            break
    soc1 = float(bs["soc_percent"][0])
    bat = core.setup.car.battery if core.setup.is_bev else core.setup.driveline.battery
    table = np.asarray(bat.ocv_vs_soc_cell_v)
    soc_grid = np.linspace(soc1, soc0, 201)
    mean_ocv = float(np.mean(np.interp(soc_grid, table[:, 0], table[:, 1]))) * float(bat.cells_in_series)
    chemical_j = (soc0 - soc1) / 100.0 * float(np.asarray(bs["capacity_ah"])[0]) * 3600.0 * mean_ocv
    terminal_j = chemical_j - (float(bs["resistive_loss_j"][0]) - loss0)
    booked_j = 0.0 if core.setup.is_bev else float(core.chain.state["acc_j"][0, K.A_PROP_BOOKED])
    assert abs(terminal_j) > 1e4  # a real amount of energy moved
    assert -total * 1000.0 == pytest.approx(terminal_j + booked_j, rel=5e-3)
    assert core.energy_j()["consumed"][0] == pytest.approx(-total * 1000.0, rel=1e-9)


def test_reward_weights_scale_their_terms_and_bad_weights_are_refused():
    rows = []
    for w in ({}, {"energy_per_kj": 2.0, "decel_error_per_mps2_sq_s": 0.0, "jerk_per_mps3_sq_s": 0.0}):
        env = gym.make("RegenBraking-v0", control_period_s=0.1, reward_weights=w)
        env.reset(seed=1)
        terms = np.zeros(4)
        for _ in range(200):
            info = env.step(np.array([0.5], np.float32))[4]
            terms += [info["reward_energy"], info["reward_pedal_feel"], info["reward_safety"], info["reward_trace"]]
        rows.append(terms)
    assert rows[1][0] == pytest.approx(2.0 * rows[0][0], rel=1e-9)
    assert rows[0][1] > 0 and rows[1][1] == 0.0
    with pytest.raises(ValueError, match="unknown name"):
        RewardWeights.from_mapping({"energy": 1.0})
    with pytest.raises(ValueError, match="slip_per_s"):
        RewardWeights(slip_per_s=-1.0)


@pytest.mark.parametrize("bad, match", [(np.array([np.nan], np.float32), "nan"),
                                        (np.array([np.inf], np.float32), "inf"),
                                        (np.zeros(3, np.float32), "shape"),
                                        (np.array(["x"]), "numeric")])
def test_bad_actions_are_refused_and_leave_the_state_untouched(bad, match):
    env = gym.make("RegenBraking-v0", control_period_s=0.05)
    env.reset(seed=0)
    for _ in range(5):
        env.step(np.array([0.4], np.float32))
    core = env.unwrapped.core
    before = [x.copy() for x in (core.plant.state, core.chain.state, core.obs.out, core.regen_wheel_nm,
                                 core.plant.meas, core.chain.battery_state, core.ep_steps)]
    with pytest.raises(ValueError, match=match):
        env.unwrapped.step(bad)
    after = (core.plant.state, core.chain.state, core.obs.out, core.regen_wheel_nm, core.plant.meas,
             core.chain.battery_state, core.ep_steps)
    for b, a in zip(before, after, strict=True):
        assert b.tobytes() == a.tobytes()
    obs = env.step(np.array([0.4], np.float32))[0]  # still steps normally
    assert np.all(np.isfinite(obs))


def test_vector_env_refuses_bad_actions_too():
    v = RegenBrakingVectorEnv(num_envs=2)
    v.reset(seed=0)
    with pytest.raises(ValueError, match=r"at index \(1, 0\)"):
        v.step(np.array([[0.1], [np.nan]]))
    with pytest.raises(ValueError, match="shape"):
        v.step(np.zeros((3, 1)))


def test_actions_out_of_range_are_clipped_to_the_motor_peak():
    env = gym.make("RegenBraking-v0", control_period_s=0.05)
    env.reset(seed=0)
    core = env.unwrapped.core
    env.step(np.array([7.0], np.float32))
    assert core.regen_wheel_nm[0, 0] == pytest.approx(core.peak_wheel_torque_nm[0])
    env.step(np.array([-3.0], np.float32))
    assert core.regen_wheel_nm[0, 0] == 0.0


def test_control_period_must_be_whole_physics_steps():
    with pytest.raises(ValueError, match="control_period_s"):
        gym.make("RegenBraking-v0", control_period_s=0.0015)
    env = gym.make("RegenBraking-v0", control_period_s=0.001)
    env.reset(seed=0)
    t0 = env.unwrapped.core.plant.state["t"][0]
    env.step(np.zeros(1, np.float32))
    assert env.unwrapped.core.plant.state["t"][0] - t0 == pytest.approx(0.001)


def test_two_motor_layout_has_two_actions():
    from vehicle.chain import ChainParams

    env = gym.make("RegenBraking-v0", layout="rwd2")
    assert env.action_space.shape == (2,)
    assert env.unwrapped.control_spec.n_motors == 2
    assert "motor1_regen_available_nm" in env.unwrapped.observation_names
    env.reset(seed=0)
    env.step(np.array([0.2, 0.3], np.float32))
    assert ChainParams(layout="rwd2").layout == "rwd2"


@pytest.mark.parametrize("layout", ["rwd2", "fwd1", "fwd2"])
def test_bev_refuses_a_layout_other_than_its_own_motor(layout):
    """The BEV regenerates through its one rear motor: "rwd2" would give it two copies of it, fwd* a front motor."""
    for make in (lambda: gym.make("RegenBrakingBEV-v0", layout=layout),
                 lambda: gym.make_vec("RegenBrakingBEV-v0", num_envs=2, vectorization_mode="vector_entry_point",
                                      layout=layout)):
        with pytest.raises(ValueError, match=rf"layout = '{layout}': the bev-compact .*expected None or 'rwd1'"):
            make()
    assert gym.make("RegenBrakingBEV-v0", layout="rwd1").action_space.shape == (1,)


@pytest.mark.parametrize("cls", [RegenBrakingEnv, RegenBrakingBEVEnv])
def test_docstring_lists_every_kind_of_observation_signal(cls):
    doc = cls.__doc__
    section = doc[doc.index("## Observation Space"):doc.index("## Rewards")]
    assert "abs_active" in section and "ABS/ESC" in section


def test_evaluate_help_lists_every_strategy_name_make_baseline_knows(capsys, monkeypatch):
    from agents.baselines import known_names
    from regen.cli import main

    monkeypatch.setenv("COLUMNS", "1000")  # no wrapping inside a name
    with pytest.raises(SystemExit) as e:
        main(["evaluate", "--help"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    names = re.findall(r"'([^']+)'", known_names())
    assert {"retarder-<c>", "speed-gain-<c>", "coast-<decel>", "constant-<level>", "+lift-off-only"} <= set(names)
    for name in [*names, "sb3:", "zoo:"]:
        assert name in out, (name, out)


@pytest.mark.parametrize("mode", ["rgb_array"])
def test_render_returns_a_dashboard_image(mode):
    env = gym.make("RegenBraking-v0", render_mode=mode, control_period_s=0.1)
    env.reset(seed=0)
    for _ in range(30):
        env.step(np.array([0.3], np.float32))
    img = env.render()
    assert img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] == 3 and img.shape[0] >= 300
    assert img.std() > 10  # not a blank canvas
    with pytest.raises(ValueError, match="render_mode"):
        gym.make("RegenBraking-v0", render_mode="video")


def test_ppo_trains_through_the_sb3_adapter():
    from gymnasium.wrappers.vector import RecordEpisodeStatistics
    from stable_baselines3 import PPO

    from regen_env.sb3 import SB3VecEnv

    v = gym.make_vec("RegenBraking-v0", num_envs=4, vectorization_mode="vector_entry_point", max_episode_steps=100)
    venv = SB3VecEnv(RecordEpisodeStatistics(v))
    model = PPO("MlpPolicy", venv, n_steps=128, batch_size=128, n_epochs=2, device="cpu", seed=0, verbose=0)
    before = [p.detach().clone() for p in model.policy.parameters()]
    model.learn(total_timesteps=2048)
    assert model.num_timesteps >= 2048
    assert len(model.ep_info_buffer) >= 8  # 100-step episodes came back through the adapter
    lengths = [e["l"] for e in model.ep_info_buffer]
    assert max(lengths) == 100 and min(lengths) >= 1  # truncated at the limit, or a short drive's end
    assert any(not np.allclose(b.numpy(), p.detach().numpy()) for b, p in zip(before, model.policy.parameters(),
                                                                             strict=True))
    action, _ = model.predict(venv.reset(), deterministic=True)
    assert action.shape == (4, 1)


def test_human_render_mode_shows_the_dashboard_in_a_window(recwarn):
    import matplotlib

    matplotlib.use("Agg")  # no display on CI: the window machinery runs on the non-interactive canvas
    env = gym.make("RegenBraking-v0", render_mode="human", control_period_s=0.1)
    env.reset(seed=0)
    for _ in range(5):
        env.step(np.array([0.3], np.float32))
    assert env.render() is None
    viewer = env.unwrapped._viewer
    assert viewer is not None and viewer[1].get_array().shape[2] == 3
    env.render()
    assert env.unwrapped._viewer is viewer  # the same window is reused
    env.close()
    assert env.unwrapped._viewer is None


def test_parallel_and_serial_kernels_give_the_same_steps(monkeypatch):
    """Small batches run on one thread (vehicle.plant.PARALLEL_MIN_ENV_STEPS); the parallel kernels that large
    batches take must give the same observations, rewards and episode ends, bit for bit."""
    import regen_env.core as core

    def run(threshold: int):
        monkeypatch.setattr(core, "PARALLEL_MIN_ENV_STEPS", threshold)
        v = gym.make_vec("RegenBraking-v0", num_envs=3, vectorization_mode="vector_entry_point",
                         control_period_s=0.05)
        obs, _ = v.reset(seed=5)
        out = [obs]
        rng = np.random.default_rng(11)
        for _ in range(60):
            obs, rew, term, trunc, _ = v.step(rng.uniform(0.0, 1.0, (3, v.core.n_motors)).astype(np.float32))
            out += [obs, rew, term, trunc]
        v.close()
        return out

    serial, parallel = run(1 << 30), run(1)
    assert all(np.array_equal(a, b) for a, b in zip(serial, parallel, strict=True))
    assert np.ptp(np.concatenate([o.ravel() for o in serial[::4]])) > 0  # the drive moved


def test_a_drive_index_outside_the_pool_is_refused_naming_the_range():
    env = gym.make("RegenBraking-v0", control_period_s=0.1)
    obs, _ = env.reset(seed=1, options={"drive": 2})
    n = len(env.unwrapped.core.sampler.pool)
    for bad in (n, -1):
        with pytest.raises(ValueError, match=rf"drive = \[{bad}\]: expected pool rows \(drive indices\) in \[0, {n}\)"):
            env.reset(options={"drive": bad})
    for bad in (2.7, True, "2"):
        with pytest.raises(ValueError, match=r"options\['drive'\] = .*: expected an integer pool row"):
            env.reset(options={"drive": bad})
    again, _ = env.reset(seed=1, options={"drive": np.int64(2)})  # nothing was changed by the refused resets
    np.testing.assert_array_equal(obs, again)
