"""What every hidden-effect test asks of a calibration result (`CalibrationResult.as_json()`)."""

from __future__ import annotations


def injected_fit(truth: dict, j: dict, label: object = None) -> list[dict]:
    """Assert the top finding is the injected effect truth["effect"], or is reported not separable from it,
    and that the median held-out error was cut by at least 60 %; return the injected effect's own fitted
    parameters (the top finding's, or its candidate row when it is the pick's not-separable partner)."""
    assert j["findings"], (label, truth, "not found; candidates", j["candidates"])
    top = j["findings"][0]["effect"]
    partners = {n for pair in j["not_separable"] for n in pair if top in pair}
    assert top == truth["effect"] or truth["effect"] in partners, (label, truth, top, j["not_separable"])
    before, after = j["baseline"]["median_held_out_error"], j["final"]["median_held_out_error"]
    assert after <= 0.4 * before, (label, truth, before, after)
    return (j["findings"][0]["parameters"] if top == truth["effect"] else
            next(c["parameters"] for c in j["candidates"] if c["effect"] == truth["effect"]))
