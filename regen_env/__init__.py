"""Gymnasium environments for additive regenerative-braking strategies, registered on import:
RegenBraking-v0 (the thesis car, regen emulated by its EHB) and RegenBrakingBEV-v0 (a battery-electric car,
regen by its motor). Both have a native vector env (gym.make_vec(..., vectorization_mode="vector_entry_point"))."""

from gymnasium.envs.registration import register, registry

from .envs import DEFAULT_MAX_EPISODE_STEPS

for _id, _ep, _vep in (("RegenBraking-v0", "regen_env.envs:RegenBrakingEnv", "regen_env.envs:make_vector"),
                       ("RegenBrakingBEV-v0", "regen_env.envs:RegenBrakingBEVEnv", "regen_env.envs:make_vector_bev")):
    if _id not in registry:
        register(id=_id, entry_point=_ep, vector_entry_point=_vep, max_episode_steps=DEFAULT_MAX_EPISODE_STEPS)

__all__ = ["DEFAULT_MAX_EPISODE_STEPS"]
