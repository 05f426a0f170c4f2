"""Plant parameters: the shipped preset, unit-bearing names, overrides, per-env values and refusals."""

from __future__ import annotations

import dataclasses
import re
import tomllib
from importlib import resources

import numpy as np
import pytest
from conftest import check_range_bounds

from vehicle.params import (
    SECTIONS,
    ParameterError,
    PlantParams,
    all_sections,
    load_preset,
    params_from_dict,
    per_env,
    preset_names,
)
from vehicle.plant import Plant

PRESET = "saab-93-ehb"

# Unit suffixes a quantity's name may end with (SI, plus rpm, deg and degC where the thesis uses them).
UNIT_SUFFIXES = (
    "_kg", "_m", "_m2", "_kg_m2", "_kg_m3", "_mps", "_mps2", "_s", "_hz", "_rad_s", "_rpm", "_deg", "_c",
    "_pa", "_pa_per_s", "_w", "_nm", "_per_s", "_per_s2", "_per_k2", "_mps2_per_pa", "_w_per_m_k",
    "_w_per_m2_k", "_j_per_kg_k", "_w_s05_per_m25_k", "_per_pa",
)
# Endings of quantities that are dimensionless by design (ratios, fractions, counts, friction coefficients).
DIMENSIONLESS_SUFFIXES = (
    "_fraction", "_coefficient", "_ratio", "_ratios", "_efficiency", "_slope_above_knee", "_pistons_per_pad",
    "_mu_peak", "_mu_floor", "_mu_vs_temperature", "_mu_manufacturer", "_temperature_weight",
)



def preset_text() -> str:
    return resources.files("vehicle.presets").joinpath(f"{PRESET}.toml").read_text(encoding="utf-8")


def without_section(text: str, section: str) -> str:
    """The preset text with one [section] table (header and body) removed."""
    out, skip = [], False
    for line in text.splitlines():
        header = re.match(r"^\[([^\]]+)\]\s*$", line)
        if header:
            skip = header.group(1) == section
        if not skip:
            out.append(line)
    return "\n".join(out) + "\n"


def replace_line(text: str, section: str, key: str, new: str | None) -> str:
    """Replace (or with None drop) the `key = ...` line inside [section]."""
    out, current, done = [], None, False
    for line in text.splitlines():
        header = re.match(r"^\[([^\]]+)\]\s*$", line)
        if header:
            current = header.group(1)
        if current == section and re.match(rf"^{re.escape(key)}\s*=", line):
            done = True
            if new is not None:
                out.append(new)
            continue
        out.append(line)
    assert done, f"[{section}] {key} not found in the preset"
    return "\n".join(out) + "\n"


def write(tmp_path, text: str, name: str = "car.toml"):
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


@pytest.fixture(scope="module")
def p() -> PlantParams:
    return load_preset(PRESET)


# ------------------------------------------------------------------------------------------ the preset


def test_preset_is_shipped_and_loads(p: PlantParams) -> None:
    assert PRESET in preset_names()
    assert p.name == PRESET
    assert p.n_envs == 1
    assert set(p.sections()) == set(SECTIONS) | {"abs"}  # the optional section it has: the OEM ABS
    for name, cls in {**SECTIONS, "abs": all_sections()["abs"]}.items():
        assert isinstance(getattr(p, name), cls)


def nudged_text(text: str, factor: float) -> tuple[str, int]:
    """The preset with every scalar float (`key = 1.5`, `key = 2.0e4`) inside a section multiplied by factor."""
    out, n, section = [], 0, None
    for line in text.splitlines():
        header = re.match(r"^\[([^\]]+)\]\s*$", line)
        if header:
            section = header.group(1)
        m = re.match(r"^(\w+) = (-?\d+\.\d*(?:e-?\d+)?)\s*$", line)
        if m and section in SECTIONS:
            line = f"{m.group(1)} = {float(m.group(2)) * factor!r}"
            n += 1
        out.append(line)
    return "\n".join(out) + "\n", n


def test_loader_reads_every_number_from_the_file(p: PlantParams) -> None:
    """The loader on a TOML whose numbers all differ from the shipped preset's (x 1.001): each field holds the
    file's value, not the preset's or a default, so a loader that ignored a key could not pass."""
    text, n = nudged_text(preset_text(), 1.001)
    assert n > 80
    data, orig = tomllib.loads(text), tomllib.loads(preset_text())
    q = params_from_dict(data, origin="nudged")
    changed = 0
    for sec in SECTIONS:
        for key, value in data.get(sec, {}).items():
            if isinstance(value, float) and value != orig[sec][key]:
                assert getattr(getattr(q, sec), key) == value, (sec, key)
                assert getattr(getattr(p, sec), key) == orig[sec][key]
                changed += 1
    assert changed > 80  # every non-zero scalar of the preset


def test_preset_values_are_the_toml_values(p: PlantParams) -> None:
    """Every field holds exactly what the TOML says (tables as tuples of rows); defaults fill the rest. (A check
    of the loader only: the preset's values themselves are checked against the thesis in the next tests.)"""
    data = tomllib.loads(preset_text())
    for sec in SECTIONS:
        obj = getattr(p, sec)
        for f in dataclasses.fields(obj):
            value = getattr(obj, f.name)
            if f.name in data[sec]:
                raw = data[sec][f.name]
                if isinstance(raw, list):
                    assert np.array_equal(np.asarray(value, dtype=float), np.asarray(raw, dtype=float)), (sec, f.name)
                elif isinstance(raw, str):
                    assert value == raw
                else:
                    assert value == float(raw), (sec, f.name)
            else:
                assert f.default is not dataclasses.MISSING, f"{sec}.{f.name} is neither in the TOML nor defaulted"
                assert value == f.default


def test_preset_sources_name_real_fields(p: PlantParams) -> None:
    assert len(p.sources) > 20
    for key, text in p.sources.items():
        sec, _, name = key.partition(".")
        sections = all_sections()
        assert sec in sections and name in {f.name for f in dataclasses.fields(sections[sec])}, key
        assert isinstance(text, str) and len(text) > 10, key


def test_preset_is_physically_consistent(p: PlantParams) -> None:
    # thesis Table 2: torque per longitudinal acceleration m r / 2 = 297.8 kg m on the front torque wheels
    assert p.chassis.mass_kg * p.wheel.front_rolling_radius_m / 2.0 == pytest.approx(297.8, rel=0.002)
    for axle in ("front", "rear"):
        d = getattr(p, f"{axle}_disc")
        ring = (d.inner_radius_m, d.outer_radius_m)
        # both calipers act on the friction ring, the EHB pads over the outer part from their inner edge on
        assert ring[0] < getattr(p.oem_brake, f"{axle}_effective_radius_m") < ring[1]
        assert ring[0] <= d.ehb_pad_inner_radius_m < getattr(p.ehb, f"{axle}_effective_radius_m") < ring[1]
        assert (d.vented == "yes") == (d.vent_area_m2 > 0)
    # thesis 5.3.1 / 6.4: SBC accumulator 160 bar, 0.05 s reaction; 6.2.2: torque wheel delay 244 ms
    assert p.ehb.pressure_max_pa == pytest.approx(160e5)
    assert p.ehb.dead_time_s == pytest.approx(0.05)
    assert p.sensors.torque_wheel_delay_s == pytest.approx(0.244)
    # thesis 5.4: AP Racing CP5317 / CP5316 pistons 41.28 / 38.10 mm
    assert p.ehb.front_piston_diameter_m == pytest.approx(0.04128)
    assert p.ehb.rear_piston_diameter_m == pytest.approx(0.03810)
    # thesis 6.3.2: front OEM pads 0.41-0.43 at low to medium temperature, dropping continuously beyond
    mu = np.asarray(p.oem_brake.front_pad_mu_vs_temperature)
    low, hot = mu[(mu[:, 0] >= 20.0) & (mu[:, 0] <= 200.0)], mu[mu[:, 0] >= 300.0]
    assert np.all((low[:, 1] >= 0.41) & (low[:, 1] <= 0.43)) and np.all(np.diff(hot[:, 1]) < 0.0)
    # thesis 6.3.1: EHB pads ~0.1 below the maker's ~0.45, parabolic in temperature
    assert p.ehb.pad_mu_peak == pytest.approx(0.35)
    # the OEM rear circuit never exceeds the front (EBD approximation)
    assert 0.0 <= p.oem_brake.rear_slope_above_knee <= 1.0


# ------------------------------------------------------------------------------------------ unit names


def _quantity_fields():
    for sec, cls in SECTIONS.items():
        for f in dataclasses.fields(cls):
            if "choice" in f.metadata:  # a model switch, not a quantity
                continue
            yield sec, f


def test_every_field_names_its_unit_or_is_dimensionless() -> None:
    unnamed = []
    for sec, f in _quantity_fields():
        if f.name.endswith(UNIT_SUFFIXES) or f.name.endswith(DIMENSIONLESS_SUFFIXES):
            continue
        unnamed.append(f"{sec}.{f.name}")
    assert not unnamed, f"fields without a unit in their name: {unnamed}"


def test_unit_suffixes_agree_with_the_allowed_ranges() -> None:
    """The range of each field fits what its unit says (fractions in [0, 1], times and sizes >= 0, ...)."""
    for sec, f in _quantity_fields():
        if "range" not in f.metadata:
            continue
        lo, hi = f.metadata["range"]
        path = f"{sec}.{f.name}"
        assert lo < hi, path
        if f.name.endswith(("_fraction", "_efficiency")):
            assert 0.0 <= lo and hi <= 1.0, path
        if f.name.endswith(("_kg", "_m", "_m2", "_kg_m2", "_kg_m3", "_s", "_hz", "_w", "_pa", "_w_per_m_k",
                            "_coefficient", "_rpm", "_per_s", "_per_k2", "_w_per_m2_k", "_mps2_per_pa")) and \
                not f.name.endswith("_mu_per_pa"):  # a relative change per Pa may be negative
            assert lo >= 0.0, path
        if f.name.endswith("_c"):
            assert lo >= -273.15, path


# ------------------------------------------------------------------------------------------ overrides


def test_override_replaces_and_validates(p: PlantParams) -> None:
    q = p.replace(**{"chassis.mass_kg": 1500})
    assert q.chassis.mass_kg == 1500.0 and isinstance(q.chassis.mass_kg, float)
    assert p.chassis.mass_kg == 1880.0  # the original is untouched (frozen)
    assert q.chassis.wheelbase_m == p.chassis.wheelbase_m and q.ehb == p.ehb
    assert p.replace(chassis__mass_kg=1600.0).chassis.mass_kg == 1600.0
    assert load_preset(PRESET, **{"sim.physics_dt_s": 5e-4}).sim.physics_dt_s == 5e-4
    q = p.replace(**{"front_disc.model": "pie", "rear_disc.model": "lumped"})
    assert (q.front_disc.model, q.rear_disc.model) == ("pie", "lumped")
    q = p.replace(**{"oem_brake.rear_pad_mu_vs_temperature": [[0.0, 0.4], [500.0, 0.38]]})
    assert q.oem_brake.rear_pad_mu_vs_temperature == ((0.0, 0.4), (500.0, 0.38))
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.chassis.mass_kg = 1.0  # type: ignore[misc]


@pytest.mark.parametrize(
    ("overrides", "patterns"),
    [
        ({"chassis.mass_kg": -5.0}, ["chassis.mass_kg", "-5.0", "[300.0, 5000.0]"]),
        ({"chassis.mass_kg": float("nan")}, ["chassis.mass_kg", "nan"]),
        ({"chassis.mass_kg": float("inf")}, ["chassis.mass_kg", "inf"]),
        ({"chassis.mass_kg": "heavy"}, ["chassis.mass_kg", "'heavy'"]),
        ({"chassis.mass_kg": True}, ["chassis.mass_kg", "True"]),
        ({"wheel.front_inertia_kg_m2": 0.0}, ["wheel.front_inertia_kg_m2", "0.0", "[0.2, 10.0]"]),
        ({"front_disc.model": "cubic"}, ["front_disc.model", "'cubic'", "lumped", "pie", "radial"]),
        ({"rear_disc.vented": "maybe"}, ["rear_disc.vented", "'maybe'"]),
        ({"chassis.mass": 1500.0}, ["chassis.mass", "unknown field", "mass_kg"]),
        ({"chasis.mass_kg": 1500.0}, ["chasis.mass_kg", "chassis"]),
        ({"mass_kg": 1500.0}, ["mass_kg", "section.field"]),
        ({"chassis.mass_kg": (1500.0, float("nan"), 1600.0)}, ["chassis.mass_kg[1]", "nan"]),
        ({"chassis.mass_kg": (1500.0, 100.0)}, ["chassis.mass_kg[1]", "100.0"]),
        ({"chassis.mass_kg": ()}, ["chassis.mass_kg", "[]"]),
        ({"chassis.mass_kg": (1500.0, 1600.0), "chassis.cg_height_m": (0.5, 0.5, 0.6)},
         ["different lengths", "[2, 3]"]),
        ({"chassis.mass_kg": (1500.0, 1600.0), "sim.ambient_temperature_c": (0.0, 10.0, 20.0)},
         ["different lengths", "[2, 3]"]),
        ({"rear_disc.inner_radius_m": 0.15}, ["rear_disc.inner_radius_m", "0.15", "outer_radius_m", "0.146"]),
        ({"front_disc.radial_surface_mass_fraction": 0.5, "front_disc.radial_vent_mass_fraction": 0.5},
         ["front_disc.radial_surface_mass_fraction", "0.95"]),
        ({"engine.gear_ratios": [3.0, 3.5]}, ["engine.gear_ratios", "decreasing"]),
        ({"engine.downshift_speed_rpm": 3000.0}, ["engine.downshift_speed_rpm", "3000.0", "upshift_speed_rpm"]),
        ({"oem_brake.pedal_map_front_pa": [[0.0, 0.0], [0.05, 3e6], [0.04, 5e6]]},
         ["oem_brake.pedal_map_front_pa", "increase", "0.05", "0.04"]),
        ({"oem_brake.pedal_map_front_pa": [[0.0, 0.0]]}, ["oem_brake.pedal_map_front_pa", "shape", "(1, 2)"]),
        ({"front_disc.specific_heat_j_per_kg_k": [[0.0, 450.0], [200.0, float("nan")]]},
         ["front_disc.specific_heat_j_per_kg_k", "NaN"]),
        ({"engine.torque_curve_nm": "flat"}, ["engine.torque_curve_nm", "'flat'"]),
    ],
    ids=["negative", "nan", "inf", "string", "bool", "zero_inertia", "choice", "choice_rear", "unknown_field",
         "unknown_section", "no_section", "per_env_nan", "per_env_low", "per_env_empty", "lengths_same_section",
         "lengths_across_sections", "inner_above_outer", "radial_fractions", "gears_increasing",
         "shift_speeds", "table_not_increasing", "table_one_row", "table_nan", "table_not_numbers"],
)
def test_bad_override_refused_naming_field_and_value(p: PlantParams, overrides: dict, patterns: list[str]) -> None:
    with pytest.raises(ParameterError) as e:
        p.replace(**overrides)
    msg = str(e.value)
    for pat in patterns:
        assert pat in msg, (pat, msg)


def test_parameter_error_is_a_value_error() -> None:
    assert issubclass(ParameterError, ValueError)


# ------------------------------------------------------------------------------------------ per-env values


def test_per_env_tuples_broadcast_and_set_n_envs(p: PlantParams) -> None:
    masses = (1500.0, 1700.0, 1900.0)
    q = p.replace(**{"chassis.mass_kg": masses, "sim.ambient_temperature_c": [0.0, 10.0, 20.0]})
    assert q.n_envs == 3
    assert q.chassis.mass_kg == masses and isinstance(q.chassis.mass_kg, tuple)
    assert q.sim.ambient_temperature_c == (0.0, 10.0, 20.0)
    assert p.replace(**{"chassis.mass_kg": np.array([1500.0, 1600.0])}).n_envs == 2
    assert p.replace(**{"chassis.mass_kg": (1500.0,)}).n_envs == 1
    np.testing.assert_array_equal(per_env(q.chassis.mass_kg, 3), masses)
    np.testing.assert_array_equal(per_env(q.chassis.wheelbase_m, 3), [p.chassis.wheelbase_m] * 3)
    with pytest.raises(ParameterError, match=r"chassis\.mass_kg has 3 per-env values, expected 1 or 4"):
        per_env(q.chassis.mass_kg, 4, "chassis.mass_kg")
    # the plant takes its batch size from the parameters and gives each env its own value
    plant = Plant(q)
    assert plant.n == 3
    from vehicle import cycles

    plant.reset(cycles.coast_down())
    np.testing.assert_array_equal(plant.kp["mass"], masses)
    np.testing.assert_array_equal(plant.kp["ambient"], [0.0, 10.0, 20.0])
    np.testing.assert_array_equal(plant.kp["wheelbase"], [p.chassis.wheelbase_m] * 3)
    with pytest.raises(ValueError, match="per-env values for 3 envs"):
        Plant(q, n_envs=4)
    assert Plant(p, n_envs=5).n == 5  # scalars broadcast to any batch


# ------------------------------------------------------------------------------------------ preset files


def test_preset_file_round_trip(tmp_path) -> None:
    q = load_preset(write(tmp_path, preset_text()))
    assert q.sections() == load_preset(PRESET).sections()


@pytest.mark.parametrize(
    ("edit", "patterns"),
    [
        (lambda t: without_section(t, "sim"), ["missing section", "'sim'"]),
        (lambda t: without_section(t, "rear_disc"), ["missing section", "'rear_disc'"]),
        (lambda t: t + "\n[gearbox]\nratio = 3.0\n", ["unknown section", "'gearbox'"]),
        (lambda t: replace_line(t, "chassis", "mass_kg", None), ["[chassis]", "lacks", "'mass_kg'"]),
        (lambda t: replace_line(t, "chassis", "mass_kg", "mass_kg = 1880.0\nmass_lb = 4145.0"),
         ["[chassis]", "unknown field", "'mass_lb'"]),
        (lambda t: replace_line(t, "chassis", "mass_kg", "mass_kg = -1880.0"), ["chassis.mass_kg", "-1880.0"]),
        (lambda t: replace_line(t, "rear_disc", "mass_kg", "mass_kg = 0.5"), ["rear_disc.mass_kg", "0.5"]),
        (lambda t: replace_line(t, "front_disc", "model", 'model = "cubic"'), ["front_disc.model", "'cubic'"]),
        (lambda t: replace_line(t, "chassis", "mass_kg", 'mass_kg = "heavy"'), ["chassis.mass_kg", "'heavy'"]),
        (lambda t: replace_line(t, "chassis", "mass_kg", "mass_kg = = 1880"), ["invalid TOML", "line"]),
        (lambda t: t.replace("[chassis]", "[chassis", 1), ["invalid TOML"]),
        (lambda t: replace_line(t, "chassis", "mass_kg", "mass_kg = [1500.0, 1600.0]").replace(
            "cg_height_m = 0.55", "cg_height_m = [0.5, 0.5, 0.6]"), ["different lengths", "[2, 3]"]),
    ],
    ids=["no_sim", "no_rear_disc", "unknown_section", "missing_field", "unknown_field", "negative_mass",
         "rear_disc_prefix", "bad_choice", "string_number", "bad_toml_value", "bad_toml_header",
         "per_env_lengths"],
)
def test_bad_preset_file_refused(tmp_path, edit, patterns: list[str]) -> None:
    path = write(tmp_path, edit(preset_text()))
    with pytest.raises(ParameterError) as e:
        load_preset(path)
    msg = str(e.value)
    for pat in patterns:
        assert pat in msg, (pat, msg)


def test_structural_errors_name_the_file(tmp_path) -> None:
    path = write(tmp_path, without_section(preset_text(), "sim"))
    with pytest.raises(ParameterError, match=re.escape(str(path))):
        load_preset(path)
    path = write(tmp_path, "[chassis\n", "broken.toml")
    with pytest.raises(ParameterError, match=re.escape(str(path))):
        load_preset(path)


def test_unknown_preset_name_lists_the_shipped_ones() -> None:
    with pytest.raises(ParameterError) as e:
        load_preset("saab-95")
    assert "'saab-95'" in str(e.value) and PRESET in str(e.value)


def test_missing_preset_file_names_its_absolute_path_and_the_shipped_presets(tmp_path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    with pytest.raises(ParameterError) as e:
        load_preset("my-car.toml")
    msg = str(e.value)
    assert msg == (f"preset 'my-car.toml': no such file ({tmp_path.resolve() / 'my-car.toml'}) and no shipped "
                   f"preset of that name; shipped: {', '.join(preset_names())}")
    assert PRESET in msg


def test_section_that_is_not_a_table_refused() -> None:
    data = tomllib.loads(preset_text())
    data["sim"] = 5
    with pytest.raises(ParameterError, match=r"\[sim\] must be a table"):
        params_from_dict(data)


def test_every_required_field_is_checked_on_load() -> None:
    """Dropping any field without a default from the preset is refused, naming that field."""
    data = tomllib.loads(preset_text())
    checked = 0
    for sec, cls in SECTIONS.items():
        for f in dataclasses.fields(cls):
            if f.default is not dataclasses.MISSING or f.default_factory is not dataclasses.MISSING:
                continue
            broken = {k: (dict(v) if isinstance(v, dict) else v) for k, v in data.items()}
            del broken[sec][f.name]
            with pytest.raises(ParameterError, match=re.escape(f"'{f.name}'")):
                params_from_dict(broken)
            checked += 1
    assert checked > 50


def test_every_range_bound_is_enforced(p: PlantParams) -> None:
    """Just outside each field's documented range is refused with the field's path; the bounds themselves
    are accepted."""
    assert check_range_bounds(p, SECTIONS) > 50
