"""Road surfaces: Burckhardt's mu-slip curve mu(s) = c1 (1 - exp(-c2 s)) - c3 s; and the air along the road.

Source: M. Burckhardt, Fahrwerktechnik: Radschlupf-Regelsysteme, Vogel 1993; coefficients as tabulated in
U. Kiencke and L. Nielsen, Automotive Control Systems, Springer 2005, Table 7.2. Air: ISO 2533:1975
(International Standard Atmosphere).
"""

from __future__ import annotations

import numpy as np

SURFACES: dict[str, tuple[float, float, float]] = {
    "dry": (1.2801, 23.99, 0.52),  # dry asphalt
    "wet": (0.857, 33.822, 0.347),  # wet asphalt
    "cobble_dry": (1.3713, 6.4565, 0.6691),
    "cobble_wet": (0.4004, 33.708, 0.1204),
    "snow": (0.1946, 94.129, 0.0646),
    "ice": (0.05, 306.39, 0.0),
}


# ISO 2533 troposphere: sea-level pressure, temperature lapse, and the exponent g M / (R L)
ISA_P0_PA = 101_325.0
ISA_T0_K = 288.15
ISA_LAPSE_K_PER_M = 0.0065
ISA_EXPONENT = 5.25588
DRY_AIR_GAS_CONSTANT_J_KG_K = 287.05


def air_density_kg_m3(altitude_m: float | np.ndarray, temperature_c: float | np.ndarray) -> np.ndarray:
    """Dry-air density at an altitude (ISA pressure, ISO 2533) and the air's own temperature (ideal gas,
    rho = p / (R T)): 1.225 at sea level and 15 degC, 1.106 at 574 m and 25 degC (Munich in summer); over the
    accepted inputs 0.49 .. 1.68, within chassis.air_density_kg_m3's range."""
    h = np.asarray(altitude_m, dtype=float)
    t = np.asarray(temperature_c, dtype=float)
    if not np.all(np.isfinite(h)) or np.any((h < -500.0) | (h > 6000.0)):
        raise ValueError(f"altitude_m = {h.tolist()}: expected finite metres within -500 .. 6000 (roads)")
    if not np.all(np.isfinite(t)) or np.any((t < -60.0) | (t > 60.0)):
        raise ValueError(f"temperature_c = {t.tolist()}: expected finite degC within -60 .. 60")
    p = ISA_P0_PA * (1.0 - ISA_LAPSE_K_PER_M * h / ISA_T0_K) ** ISA_EXPONENT
    return p / (DRY_AIR_GAS_CONSTANT_J_KG_K * (t + 273.15))


def peak_mu(surface: str) -> float:
    """Peak adhesion coefficient of a surface (maximum of the Burckhardt curve over 0 < s <= 1)."""
    c1, c2, c3 = SURFACES[surface]
    s = np.linspace(1e-4, 1.0, 20001)
    return float(np.max(c1 * (1.0 - np.exp(-c2 * s)) - c3 * s))


def surface_coefficients(road: str | tuple[str, str, str, str] | list, n: int) -> np.ndarray:
    """Burckhardt coefficients per env and corner, shape (n, 4, 3).

    `road` is a surface name (all four wheels), "split:LEFT:RIGHT" (mu-split, e.g. "split:dry:ice"),
    a tuple of four names (FL, FR, RL, RR), or a list of n such specs (one per env).
    """
    if isinstance(road, list):
        if len(road) != n:
            raise ValueError(f"road: {len(road)} per-env surfaces given, expected {n}")
        return np.concatenate([surface_coefficients(r, 1) for r in road], axis=0)
    if isinstance(road, str) and road.startswith("split:"):
        parts = road.split(":")
        if len(parts) != 3:
            raise ValueError(f"road = {road!r}: expected 'split:LEFT:RIGHT'")
        corners = (parts[1], parts[2], parts[1], parts[2])
    elif isinstance(road, str):
        corners = (road,) * 4
    else:
        corners = tuple(road)
        if len(corners) != 4:
            raise ValueError(f"road = {road!r}: expected four surface names FL, FR, RL, RR")
    for c in corners:
        if c not in SURFACES:
            raise ValueError(f"road surface {c!r} unknown; known: {sorted(SURFACES)} or 'split:LEFT:RIGHT'")
    coef = np.array([SURFACES[c] for c in corners], dtype=np.float64)
    return np.broadcast_to(coef, (n, 4, 3)).copy()
