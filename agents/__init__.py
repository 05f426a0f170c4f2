"""Regen strategies (hand-coded baselines and stable-baselines3 policies) arrive with the environments."""

from agents.baselines import (
    BASELINES,
    NEGATIVE_CONTROLS,
    CoastRegen,
    ConstantRegen,
    NoRegen,
    PanicRampOut,
    ProportionalRegen,
    RandomToggle,
    RegenUnderThrottle,
    SlipRampOut,
    SpeedScheduledRegen,
    WithheldUnderThrottle,
    make_policy,
)
from agents.policy import ControlSpec, Policy

__all__ = [
    "BASELINES",
    "NEGATIVE_CONTROLS",
    "CoastRegen",
    "ConstantRegen",
    "ControlSpec",
    "NoRegen",
    "PanicRampOut",
    "Policy",
    "ProportionalRegen",
    "RandomToggle",
    "RegenUnderThrottle",
    "SlipRampOut",
    "SpeedScheduledRegen",
    "WithheldUnderThrottle",
    "make_policy",
]
