"""Every strategy by its name: the hand-coded ones (agents.baselines) and trained models (agents.trained)."""

from __future__ import annotations

from agents.baselines import known_names, make_baseline, split_wrappers, wrap
from regen_env.policy import Policy


def make_policy(name: str) -> Policy:
    """Build a strategy from its name (unbound).

    Description:
        A hand-coded strategy's name (agents.baselines.make_baseline: "proportional-0.4", "retarder-0.02",
        "speed-gain-0.05+slip", ...), or a trained model: "sb3:PATH" (a `regen train` run directory or model
        .zip) and "zoo:NAME" (a shipped model, `regen zoo`) load it with its normalisation
        (agents.trained.TrainedPolicy). Wrapper suffixes apply to trained models too
        ("zoo:NAME+braking-only"; only known suffixes are taken off a path's end). A policy's name given back
        to make_policy builds the same strategy (with default wrapper settings).

    Arguments:
        name: the strategy's name.
    """
    if not isinstance(name, str):
        raise ValueError(f"name = {name!r}: expected a strategy name, one of {known_names()}, 'sb3:PATH' "
                         "or 'zoo:NAME'")
    base, suffixes = split_wrappers(name)
    if not base.startswith(("sb3:", "zoo:")):
        return make_baseline(name)
    from agents.trained import load_trained  # needs the rl extra

    return wrap(load_trained(base), suffixes, name)


def make_policy_of_flag(name: str, flag: str) -> Policy:
    """make_policy(name), its error naming the command-line flag that gave the name (e.g. "--policies")."""
    try:
        return make_policy(name)
    except ValueError as e:
        raise ValueError(f"{flag} {name!r}: {str(e).removeprefix(f'name = {name!r}: ')}") from None
