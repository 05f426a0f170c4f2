"""What training needs of the envs: per-env reset seeds of the native vector env, and async vectorisation."""

from __future__ import annotations

import multiprocessing

import gymnasium as gym
import numpy as np
import pytest

import regen_env  # noqa: F401
from regen_env.envs import RegenBrakingVectorEnv


def _draws(env):
    return [(d["drive"], d["road"], round(d["mass_kg"], 6), round(d["initial_soc_percent"], 6))
            for d in env.core.draws]


def test_vector_reset_uses_each_seed_of_a_list():
    env = RegenBrakingVectorEnv(num_envs=3, seed=0)
    env.reset(seed=[11, 12, 13])
    a = _draws(env)
    env.reset(seed=[11, 99, 13])
    b = _draws(env)
    assert a[0] == b[0] and a[2] == b[2] and a[1] != b[1]  # env i's first episode follows seed[i] alone
    env.reset(seed=[12, 12, 12])
    c = _draws(env)
    assert c[0] == c[1] == c[2] == a[1]  # the same seed gives the same episode in every env
    assert len(set(a)) == 3
    other = RegenBrakingVectorEnv(num_envs=3, seed=0)
    other.reset(seed=[11, 12, 13])
    assert _draws(other) == a  # reproducible in a fresh env
    env.reset(seed=[11, None, 13])
    assert _draws(env)[0] == a[0]
    with pytest.raises(ValueError, match="one seed per env"):
        env.reset(seed=[1, 2])


def test_vector_reset_list_seeds_the_autoresets_too():
    def run(seeds):
        env = RegenBrakingVectorEnv(num_envs=2, seed=0, max_episode_steps=3)
        env.reset(seed=seeds)
        for _ in range(3):  # every env truncates and autoresets from the shared generator
            env.step(np.zeros((2, 1)))
        return _draws(env)

    assert run([1, 2]) == run([1, 2])
    assert run([1, 2]) != run([1, 3])


def test_async_vectorisation_works_by_default():
    assert multiprocessing.get_start_method() == "forkserver"  # numba's GNU OpenMP pool does not survive fork
    env = gym.make_vec("RegenBraking-v0", num_envs=2, vectorization_mode="async")
    try:
        obs, _ = env.reset(seed=[1, 2])
        assert obs.shape == (2, len(env.unwrapped.single_observation_space.low))
        for _ in range(3):
            obs, rew, term, trunc, info = env.step(np.zeros((2, 1)))
        assert np.all(np.isfinite(obs)) and np.all(np.isfinite(rew))
    finally:
        env.close()
