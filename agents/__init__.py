"""Regen strategies: hand-coded baselines, trained stable-baselines3 models (agents.trained) and their training
(agents.train, agents.pareto)."""

from agents.baselines import (
    BASELINES,
    NEGATIVE_CONTROLS,
    CoastRegen,
    NoRegen,
    PanicRampOut,
    ProportionalRegen,
    RandomToggle,
    SlipRampOut,
    SpeedScheduledRegen,
    make_policy,
)
from agents.policy import ControlSpec, Policy
from agents.trained import TrainedPolicy

__all__ = [
    "BASELINES",
    "NEGATIVE_CONTROLS",
    "CoastRegen",
    "ControlSpec",
    "NoRegen",
    "PanicRampOut",
    "Policy",
    "ProportionalRegen",
    "RandomToggle",
    "SlipRampOut",
    "SpeedScheduledRegen",
    "TrainedPolicy",
    "make_policy",
]
