"""regen_env.sb3.SB3VecEnv: a native gymnasium VectorEnv (SAME_STEP autoreset) as a stable-baselines3 VecEnv.

gymnasium's own native CartPole vector env (CartPoleVectorEnv) only autoresets in the NEXT step, so the
adapter is tested on a small native vector env written here (a point mass on a line, SAME_STEP), on
gymnasium's SyncVectorEnv of CartPole-v1 in SAME_STEP mode (object-array final_obs, final_info, episode
statistics, per-env attributes), and CartPole's native vector env is the refused NEXT_STEP case.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv, VectorWrapper
from gymnasium.wrappers.vector import RecordEpisodeStatistics

from regen_env.sb3 import SB3VecEnv

N = 8


class PointMassVectorEnv(VectorEnv):
    """N point masses on a line, x' = v, v' = force (action in [-1, 1]), dt = 0.1 s. An episode terminates when
    |x| > 1 and is truncated after max_steps (both can happen in one step); observations (x, v) as float64;
    reset(options={"state": (N, 2) array}) sets the state. Autoresets in the same step,
    reporting the final observation in info["final_obs"] (mask info["_final_obs"]) and which side was
    crossed in info["side"] (mask: the terminated envs). step_info="masked" adds info["speed"] for every env
    (mask all True) and info["edge"] for the envs with |x| > 0.6 (mask), step_info="unmasked" adds
    info["speed"] without a mask; final_info=True adds info["final_info"], an object array holding a dict
    {"episode_steps": ...} for each env that ended (mask info["_final_info"])."""

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP}

    def __init__(self, num_envs: int = N, max_steps: int = 12, step_info: str | None = None,
                 final_info: bool = False, autoreset_mode: AutoresetMode | None = AutoresetMode.SAME_STEP):
        self.num_envs = num_envs
        self.max_steps = max_steps
        self.step_info = step_info
        self.final_info = final_info
        self.dt = 0.1
        self.metadata = {} if autoreset_mode is None else {"autoreset_mode": autoreset_mode}
        self.single_observation_space = spaces.Box(-np.inf, np.inf, shape=(2,), dtype=np.float64)
        self.single_action_space = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        self.observation_space = gym.vector.utils.batch_space(self.single_observation_space, num_envs)
        self.action_space = gym.vector.utils.batch_space(self.single_action_space, num_envs)
        self.state = np.zeros((num_envs, 2))
        self.steps = np.zeros(num_envs, dtype=np.int64)

    def _draw(self, n: int) -> np.ndarray:
        return np.column_stack([self.np_random.uniform(-0.8, 0.8, n), self.np_random.uniform(-2.0, 2.0, n)])

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        self.state = self._draw(self.num_envs)
        if options and "state" in options:
            self.state = np.array(options["state"], dtype=np.float64).reshape(self.num_envs, 2)
        self.steps[:] = 0
        return self.state.copy(), {}

    def step(self, actions: np.ndarray):
        assert actions.shape == (self.num_envs, 1), actions.shape
        x, v = self.state[:, 0], self.state[:, 1]
        x += self.dt * v
        v += self.dt * actions[:, 0]
        self.steps += 1
        terminated = np.abs(x) > 1.0
        truncated = self.steps >= self.max_steps
        reward = -np.abs(x)
        done = terminated | truncated
        info: dict[str, Any] = {}
        if self.step_info:
            info["speed"] = np.abs(v)
            if self.step_info == "masked":
                info["_speed"] = np.ones(self.num_envs, dtype=bool)
                info["edge"], info["_edge"] = np.sign(x).astype(np.int64), np.abs(x) > 0.6
        if done.any():
            info["final_obs"], info["_final_obs"] = self.state.copy(), done.copy()
            info["side"], info["_side"] = np.sign(x).astype(np.int64), terminated.copy()
            if self.final_info:
                info["final_info"], info["_final_info"] = np.empty(self.num_envs, dtype=object), done.copy()
                for i in np.flatnonzero(done):
                    info["final_info"][i] = {"episode_steps": int(self.steps[i])}
            self.state[done] = self._draw(int(done.sum()))
            self.steps[done] = 0
        return self.state.copy(), reward, terminated, truncated, info

    def kinetic_energy(self, mass: float = 1.0) -> np.ndarray:
        return 0.5 * mass * self.state[:, 1] ** 2


class Recorder(VectorWrapper):
    """Keeps the last actions the vector env was given and what its step returned."""

    def step(self, actions):
        self.last_actions = actions
        self.last = self.env.step(actions)
        return self.last


def cartpole_sync(n: int = N) -> VectorEnv:
    return gym.make_vec("CartPole-v1", num_envs=n, vectorization_mode="sync",
                        vector_kwargs={"autoreset_mode": AutoresetMode.SAME_STEP})


def actions_for(venv: SB3VecEnv, steps: int, seed: int = 0) -> np.ndarray:
    space = venv.action_space
    space.seed(seed)
    return np.stack([np.stack([space.sample() for _ in range(venv.num_envs)]) for _ in range(steps)])


# ------------------------------------------------------------------------------------------- refusals


def test_cartpole_native_vector_env_is_next_step_and_refused():
    envs = gym.make_vec("CartPole-v1", num_envs=N, vectorization_mode="vector_entry_point")
    assert envs.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP  # why the tests use their own env
    with pytest.raises(ValueError, match="NextStep") as e:
        SB3VecEnv(envs)
    assert "SAME_STEP" in str(e.value)


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.DISABLED, None])
def test_refuses_other_autoreset_modes(mode):
    with pytest.raises(ValueError, match="SAME_STEP") as e:
        SB3VecEnv(PointMassVectorEnv(autoreset_mode=mode))
    assert (mode.value if mode else "no metadata['autoreset_mode']") in str(e.value)


def test_refuses_unsupported_spaces():
    env = PointMassVectorEnv()
    env.single_action_space = spaces.MultiBinary(2)
    with pytest.raises(ValueError, match="Box or Discrete"):
        SB3VecEnv(env)


# ------------------------------------------------------------------------------------------- stepping


def test_step_matches_vector_env_same_step():
    rec = Recorder(PointMassVectorEnv())
    venv = SB3VecEnv(rec)
    assert venv.num_envs == N
    assert venv.observation_space.dtype == np.float32 and venv.observation_space.shape == (2,)
    venv.seed(1)
    obs = venv.reset()
    assert obs.dtype == np.float32 and obs.shape == (N, 2)
    n_term = n_trunc = 0
    for actions in actions_for(venv, 60):
        obs, rewards, dones, infos = venv.step(actions.astype(np.float64).reshape(N))  # cast and reshaped
        raw_obs, raw_rew, term, trunc, raw_info = rec.last
        assert rec.last_actions.dtype == np.float32 and rec.last_actions.shape == (N, 1)
        np.testing.assert_array_equal(rec.last_actions, actions)
        assert obs.dtype == np.float32 and rewards.dtype == np.float32 and dones.dtype == bool
        np.testing.assert_array_equal(obs, raw_obs.astype(np.float32))  # for done envs: already the reset obs
        np.testing.assert_allclose(rewards, raw_rew, rtol=1e-6)
        np.testing.assert_array_equal(dones, term | trunc)
        assert isinstance(infos, list) and len(infos) == N and all(isinstance(d, dict) for d in infos)
        for i in range(N):
            if dones[i]:
                t_obs = infos[i]["terminal_observation"]
                assert t_obs.dtype == np.float32
                np.testing.assert_array_equal(t_obs, raw_info["final_obs"][i].astype(np.float32))
                assert not np.array_equal(t_obs, obs[i])
                assert infos[i]["TimeLimit.truncated"] is bool(trunc[i] and not term[i])
                keys = {"terminal_observation", "TimeLimit.truncated"}
                if term[i]:
                    assert abs(t_obs[0]) > 1.0 and infos[i]["side"] == np.sign(t_obs[0])
                    keys.add("side")
                assert set(infos[i]) == keys
            else:
                assert infos[i] == {}
        n_term += int(term.sum())
        n_trunc += int((trunc & ~term).sum())
    assert n_term > 0 and n_trunc > 0  # both kinds of episode end were exercised


def test_sync_cartpole_final_info_and_episode_statistics():
    rec = Recorder(RecordEpisodeStatistics(cartpole_sync()))
    venv = SB3VecEnv(rec)
    venv.seed(0)
    venv.reset()
    lengths = np.zeros(N, dtype=int)
    n_done = 0
    for actions in actions_for(venv, 120):
        obs, _, dones, infos = venv.step(actions)
        assert rec.last_actions.dtype == np.int64 and rec.last_actions.shape == (N,)
        lengths += 1
        raw_info = rec.last[4]
        for i in np.flatnonzero(dones):
            ep = infos[i]["episode"]
            assert type(ep["r"]) is float and type(ep["l"]) is int and type(ep["t"]) is float
            assert ep["l"] == lengths[i] and ep["r"] == float(lengths[i])  # CartPole: +1 per step
            np.testing.assert_array_equal(infos[i]["terminal_observation"], raw_info["final_obs"][i])
            assert not np.array_equal(infos[i]["terminal_observation"], obs[i])
            assert infos[i]["TimeLimit.truncated"] is False  # CartPole's 500-step limit is not reached
            lengths[i] = 0
            n_done += 1
        for i in np.flatnonzero(~dones):
            assert "episode" not in infos[i] and "terminal_observation" not in infos[i]
    assert n_done > 0


def test_time_limit_truncation_flag_from_sync_env():
    envs = gym.make_vec("CartPole-v1", num_envs=2, vectorization_mode="sync", max_episode_steps=5,
                        vector_kwargs={"autoreset_mode": AutoresetMode.SAME_STEP})
    venv = SB3VecEnv(envs)
    venv.seed(0)
    venv.reset()
    for _ in range(4):
        _, _, dones, _ = venv.step(np.array([0, 1]))
        assert not dones.any()
    _, _, dones, infos = venv.step(np.array([0, 1]))
    assert dones.all()
    assert [d["TimeLimit.truncated"] for d in infos] == [True, True]


def test_time_limit_truncated_is_false_when_also_terminated():
    venv = SB3VecEnv(PointMassVectorEnv(num_envs=3, max_steps=1))
    # env 0 leaves |x| <= 1 in its first step (terminated, and truncated by the 1-step limit), env 1 and 2 don't
    venv.set_options({"state": [[0.95, 2.0], [0.0, 0.0], [-0.5, 1.0]]})
    venv.reset()
    _, _, dones, infos = venv.step(np.zeros((3, 1), dtype=np.float32))
    assert dones.all()
    assert [d["TimeLimit.truncated"] for d in infos] == [False, True, True]
    assert infos[0]["side"] == 1 and "side" not in infos[1]


@pytest.mark.parametrize("step_info", ["masked", "unmasked"])
def test_per_env_infos_all_and_done(step_info):
    rec = Recorder(PointMassVectorEnv(step_info=step_info))
    venv = SB3VecEnv(rec, per_env_infos="all")
    venv_done = SB3VecEnv(PointMassVectorEnv(step_info=step_info))
    assert venv_done.per_env_infos == "done"  # the default
    for v in (venv, venv_done):
        v.seed(5)
        v.reset()
    saw = {"done": 0, "edge": 0, "no edge": 0}
    for actions in actions_for(venv, 30):
        _, _, dones, infos = venv.step(actions)
        _, _, dones_d, infos_d = venv_done.step(actions)
        np.testing.assert_array_equal(dones, dones_d)
        raw = rec.last[4]
        for i in range(N):
            assert infos[i]["speed"] == raw["speed"][i] and type(infos[i]["speed"]) is float
            if step_info == "masked" and not dones[i]:
                if raw["_edge"][i]:
                    assert infos[i]["edge"] == raw["edge"][i]
                    saw["edge"] += 1
                else:
                    assert "edge" not in infos[i]
                    saw["no edge"] += 1
            if dones[i]:
                saw["done"] += 1
                assert infos_d[i]["speed"] == raw["speed"][i] and "terminal_observation" in infos_d[i]
                assert set(infos_d[i]) == set(infos[i])
            else:
                assert infos_d[i] == {}
    assert saw["done"] > 0 and (step_info == "unmasked" or min(saw.values()) > 0)


def test_final_info_as_object_array_of_dicts():
    venv = SB3VecEnv(PointMassVectorEnv(final_info=True))
    venv.seed(2)
    venv.reset()
    lengths = np.zeros(N, dtype=int)
    n_done = 0
    for actions in actions_for(venv, 30):
        _, _, dones, infos = venv.step(actions)
        lengths += 1
        for i in np.flatnonzero(dones):
            assert infos[i]["episode_steps"] == lengths[i] and "terminal_observation" in infos[i]
            assert venv.reset_infos[i] == {}
            lengths[i] = 0
            n_done += 1
    assert n_done > 0


def test_pooled_empty_infos_are_repaired_after_a_write():
    venv = SB3VecEnv(PointMassVectorEnv(max_steps=1000))
    venv.seed(0)
    venv.reset()
    zero = np.zeros((N, 1), dtype=np.float32)
    _, _, dones, infos = venv.step(zero)
    i = int(np.flatnonzero(~dones)[0])
    infos[i]["written"] = 1
    _, _, dones2, infos2 = venv.step(zero)
    assert not dones2[i]
    assert infos2[i] == {} and infos2 is not infos

    fresh = SB3VecEnv(PointMassVectorEnv(max_steps=1000), fresh_infos=True)
    fresh.reset()
    a, b = fresh.step(zero)[3], fresh.step(zero)[3]
    assert all(x is not y for x, y in zip(a, b, strict=True))


def test_step_wait_without_step_async_raises():
    venv = SB3VecEnv(PointMassVectorEnv())
    venv.reset()
    with pytest.raises(RuntimeError, match="step_async"):
        venv.step_wait()


# ------------------------------------------------------------------------------------------- seeding


def test_seeding_is_reproducible():
    def rollout(seed: int | None) -> list[np.ndarray]:
        venv = SB3VecEnv(PointMassVectorEnv())
        venv.seed(seed)
        out = [venv.reset()]
        for actions in actions_for(venv, 25):
            out.append(venv.step(actions)[0])  # includes reset observations of autoreset envs
        return out

    a, b, c = rollout(7), rollout(7), rollout(8)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)
    assert not np.array_equal(a[0], c[0])


def test_seed_is_used_once_and_per_env_for_sync_envs():
    venv = SB3VecEnv(PointMassVectorEnv())
    assert venv.seed(3) == list(range(3, 3 + N))
    first = venv.reset()
    assert venv._seeds == [None] * N
    assert not np.array_equal(venv.reset(), first)  # no seed the second time
    venv.seed(3)
    np.testing.assert_array_equal(venv.reset(), first)

    sync = SB3VecEnv(cartpole_sync(2))
    sync.seed(11)
    obs = sync.reset()
    single = [gym.make("CartPole-v1").reset(seed=s)[0] for s in (11, 12)]
    np.testing.assert_array_equal(obs, np.stack(single))  # env i got seed 11 + i


def test_reset_options_are_passed_and_must_agree():
    venv = SB3VecEnv(cartpole_sync(3))
    venv.set_options({"low": 0.2, "high": 0.3})
    obs = venv.reset()
    assert obs.min() >= 0.2 and obs.max() <= 0.3
    assert np.abs(venv.reset()).max() <= 0.05  # options used once
    venv.set_options([{"low": 0.1}, {}, {}])
    with pytest.raises(ValueError, match="options"):
        venv.reset()


# ------------------------------------------------------------------------------------------- attributes


def test_attributes_and_methods_of_a_native_vector_env():
    env = PointMassVectorEnv()
    venv = SB3VecEnv(RecordEpisodeStatistics(env))  # the attribute is found through the wrapper
    venv.reset()
    assert venv.get_attr("dt") == [0.1] * N
    assert venv.get_attr("dt", indices=[1, 3]) == [0.1, 0.1]
    assert venv.get_attr("render_mode") == [None] * N and venv.render_mode is None
    assert venv.has_attr("max_steps") and not venv.has_attr("no_such_attr")
    with pytest.raises(AttributeError):
        venv.get_attr("no_such_attr")
    venv.set_attr("dt", 0.05)
    assert env.dt == 0.05 and venv.get_attr("dt", indices=2) == [0.05]
    with pytest.raises(ValueError, match="cover all"):
        venv.set_attr("dt", 0.2, indices=[0])
    assert env.dt == 0.05
    energies = venv.env_method("kinetic_energy", mass=2.0, indices=[0, 1])
    assert len(energies) == 2
    np.testing.assert_allclose(energies[0], env.state[:, 1] ** 2)
    assert venv.env_is_wrapped(gym.Wrapper) == [False] * N


def test_attributes_and_methods_of_a_sync_vector_env():
    venv = SB3VecEnv(RecordEpisodeStatistics(cartpole_sync(3)))
    assert venv.get_attr("gravity") == [9.8, 9.8, 9.8]
    venv.set_attr("gravity", 5.0, indices=[1])
    assert venv.get_attr("gravity") == [9.8, 5.0, 9.8]
    venv.set_attr("gravity", 3.0)
    assert venv.get_attr("gravity", indices=[0, 2]) == [3.0, 3.0]
    assert venv.env_method("get_wrapper_attr", "gravity", indices=[1]) == [3.0]
    assert venv.env_method("get_wrapper_attr", "force_mag") == [10.0] * 3
    assert venv.env_is_wrapped(gym.wrappers.TimeLimit) == [True] * 3
    assert venv.env_is_wrapped(gym.wrappers.RecordEpisodeStatistics, indices=[0]) == [False]
    venv.close()
    assert venv.vector_env.closed


def test_get_images_from_a_batch_of_frames():
    class Rendering(PointMassVectorEnv):
        render_mode = "rgb_array"

        def render(self):
            return tuple(np.full((4, 6, 3), i, dtype=np.uint8) for i in range(self.num_envs))

    venv = SB3VecEnv(Rendering(num_envs=4))
    images = venv.get_images()
    assert len(images) == 4 and images[3][0, 0, 0] == 3
    assert venv.render().shape == (8, 12, 3)  # tiled 2 x 2


# ------------------------------------------------------------------------------------------- training


def test_ppo_learns_through_the_adapter():
    from stable_baselines3 import PPO

    venv = SB3VecEnv(RecordEpisodeStatistics(PointMassVectorEnv()))
    model = PPO("MlpPolicy", venv, n_steps=64, batch_size=64, n_epochs=1, device="cpu", seed=0)
    model.learn(total_timesteps=1024)
    assert model.num_timesteps >= 1024
    assert len(model.ep_info_buffer) > 0
    assert all(set(ep) >= {"r", "l", "t"} and 1 <= ep["l"] <= 12 for ep in model.ep_info_buffer)


def test_ppo_discrete_actions_through_the_adapter():
    from stable_baselines3 import PPO

    model = PPO("MlpPolicy", SB3VecEnv(cartpole_sync()), n_steps=64, batch_size=64, n_epochs=1, device="cpu",
                seed=0)
    model.learn(total_timesteps=1024)
    assert model.num_timesteps >= 1024
