"""Regen strategies: hand-coded baselines, trained stable-baselines3 models (agents.trained) and their training
(agents.train, agents.pareto)."""

from agents.baselines import (
    BASELINES,
    NEGATIVE_CONTROLS,
    BrakingOnly,
    CoastRegen,
    ConstantRegen,
    LiftOffOnly,
    NoRegen,
    PanicRampOut,
    ProportionalRegen,
    RandomToggle,
    RearAdhesionCap,
    RearAdhesionLimit,
    RegenUnderThrottle,
    RetarderRegen,
    SlipRampOut,
    SpeedGainRegen,
    SpeedScheduledRegen,
    WithheldUnderThrottle,
    make_baseline,
)
from agents.registry import make_policy
from agents.trained import TrainedPolicy
from regen_env.policy import ControlSpec, Policy

__all__ = [
    "BASELINES",
    "NEGATIVE_CONTROLS",
    "BrakingOnly",
    "CoastRegen",
    "ConstantRegen",
    "ControlSpec",
    "LiftOffOnly",
    "NoRegen",
    "PanicRampOut",
    "Policy",
    "ProportionalRegen",
    "RandomToggle",
    "RearAdhesionCap",
    "RearAdhesionLimit",
    "RegenUnderThrottle",
    "RetarderRegen",
    "SlipRampOut",
    "SpeedGainRegen",
    "SpeedScheduledRegen",
    "TrainedPolicy",
    "WithheldUnderThrottle",
    "make_baseline",
    "make_policy",
]
