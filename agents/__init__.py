"""Regen strategies (hand-coded baselines and stable-baselines3 policies) arrive with the environments."""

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
    "make_policy",
]
