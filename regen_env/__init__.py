"""Gymnasium environments for additive regenerative-braking strategies, registered on import:
RegenBraking-v0 (the thesis car, regen emulated by its EHB) and RegenBrakingBEV-v0 (a battery-electric car,
regen by its motor). Both have a native vector env (gym.make_vec(..., vectorization_mode="vector_entry_point"))."""

import multiprocessing

from gymnasium.envs.registration import register, registry

from .envs import DEFAULT_MAX_EPISODE_STEPS

for _id, _ep, _vep in (("RegenBraking-v0", "regen_env.envs:RegenBrakingEnv", "regen_env.envs:make_vector"),
                       ("RegenBrakingBEV-v0", "regen_env.envs:RegenBrakingBEVEnv", "regen_env.envs:make_vector_bev")):
    if _id not in registry:
        register(id=_id, entry_point=_ep, vector_entry_point=_vep, max_episode_steps=DEFAULT_MAX_EPISODE_STEPS)

# numba's GNU OpenMP thread pool does not survive fork(): a forked child that runs a parallel kernel is
# terminated ("fork() called from a process already using GNU OpenMP"), so gym.make_vec(...,
# vectorization_mode="async") would crash under Linux's default "fork". Unless the program chose a start method
# itself, default to "forkserver" (Python 3.14's default on Linux; stable-baselines3's SubprocVecEnv default).
# Scripts then need the usual `if __name__ == "__main__":` guard around the code that starts processes.
_methods = multiprocessing.get_all_start_methods()
if multiprocessing.get_start_method(allow_none=True) is None and "forkserver" in _methods:
    multiprocessing.set_start_method("forkserver")

__all__ = ["DEFAULT_MAX_EPISODE_STEPS"]
