"""A drive's measured conditions (air density, ambient temperature, first SOC) in its environment episodes:
set at each reset, left at the next drive's, consistent with `regen replay`, and reaching the road load."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from agents.evaluate import rollout
from regen_env.core import RegenCore, car_setup
from regen_env.scenarios import Drive, Randomisation
from vehicle import cycles
from vehicle.params import per_env
from vehicle.scenario import Scenario

EXCERPT = Path(__file__).parent / "data" / "bmw_i3_excerpt.csv"
COND = {"chassis.air_density_kg_m3": 0.9, "sim.ambient_temperature_c": 5.0, "battery.initial_soc_percent": 70.0}


def _cruise(v_mps: float = 25.0, duration_s: float = 60.0, name: str = "cruise") -> Scenario:
    t = np.arange(0.0, duration_s + 1e-9, 0.1)
    return Scenario(name=name, time_s=t, target_speed_mps=np.full(t.size, v_mps), grade=np.zeros(t.size),
                    mode="follow", initial_speed_mps=v_mps)


def _core(car: str, pool: list[Drive], n: int) -> RegenCore:
    return RegenCore(car_setup(car), n, pool=pool, randomisation=Randomisation.none())


@pytest.mark.parametrize("car", ["bev-compact", "saab-93-ehb"])
def test_conditions_set_at_reset_and_left_at_the_next_drive(car):
    core = _core(car, [Drive(_cruise(name="measured"), conditions=COND), Drive(_cruise(name="cycle"))], 2)
    setup = core.setup
    cda = float(np.mean(setup.car.chassis.drag_area_m2))
    rho0 = float(np.mean(setup.car.chassis.air_density_kg_m3))
    amb0 = float(np.mean(setup.car.sim.ambient_temperature_c))
    soc0 = float(core.chain.battery["initial_soc_percent"][1])
    core.reset_envs(rows=[0, 1])
    kp = core.plant.kp
    np.testing.assert_allclose(kp["half_rho_cda"], [0.5 * 0.9 * cda, 0.5 * rho0 * cda])
    np.testing.assert_allclose(kp["ambient"], [5.0, amb0])
    np.testing.assert_allclose(core.chain.battery_state["soc_percent"], [70.0, soc0])
    assert core.draws[0]["air_density_kg_m3"] == pytest.approx(0.9)
    assert core.draws[1]["air_density_kg_m3"] == pytest.approx(rho0)
    core.reset_envs(env_ids=[0], rows=[1])  # the measured drive's conditions must not stay with env 0
    np.testing.assert_allclose(kp["half_rho_cda"], [0.5 * rho0 * cda] * 2)
    np.testing.assert_allclose(kp["ambient"], [amb0] * 2)
    np.testing.assert_allclose(core.chain.battery_state["soc_percent"], [soc0] * 2)


def test_conditions_win_over_the_randomisation():
    core = RegenCore(car_setup("bev-compact"), 3, pool=[Drive(_cruise(), conditions=COND)],
                     randomisation=Randomisation(), seed=3)
    core.reset_envs()
    np.testing.assert_allclose(core.plant.kp["ambient"], 5.0)
    np.testing.assert_allclose(core.chain.battery_state["soc_percent"], 70.0)
    assert len(set(np.round(core.plant.kp["mass"], 3))) == 3  # the payload is still drawn per episode


def test_denser_air_costs_the_drag_work_on_a_cruise():
    """Battery energy rises with the density by at least the added drag work 0.5 d(rho) CdA int v^3 dt, and by
    no more than that through a drivetrain above 70 % efficient."""
    pool = [Drive(_cruise(name=f"rho{r}"), conditions={"chassis.air_density_kg_m3": r}) for r in (0.9, 1.5)]
    traces, _ = rollout(["no-regen"], pool, "bev-compact")
    a, b = traces["no-regen"]
    cda = float(np.mean(car_setup("bev-compact").car.chassis.drag_area_m2))
    v = 0.5 * (a.speed_mps + b.speed_mps)
    drag_j = 0.5 * 0.6 * cda * float(np.trapezoid(v**3, dx=a.dt_s))
    d_e = b.energy_consumed_j[-1] - a.energy_consumed_j[-1]
    assert drag_j > 2e4
    assert drag_j <= d_e <= drag_j / 0.7


def test_logs_drives_carry_the_replays_air():
    from agents.pareto import load_drives
    from vehicle.logs import read_logs
    from vehicle.params import load_preset
    from vehicle.replay import replay

    (drive,), _ = load_drives(str(EXCERPT))
    (lg,) = read_logs(EXCERPT, "auto")
    rho = replay(load_preset("bev-compact"), [lg])[0].air_density_kg_m3
    assert drive.conditions["chassis.air_density_kg_m3"] == pytest.approx(rho)
    assert 1.05 < rho < 1.15  # Munich, ~520 m, summer
    assert drive.conditions["sim.ambient_temperature_c"] == pytest.approx(np.mean(lg.signal("ambient_temperature_c")))
    assert drive.conditions["battery.initial_soc_percent"] == pytest.approx(lg.signal("soc_percent")[0])
    (plain,), _ = load_drives(str(EXCERPT), conditions=False)
    assert plain.conditions == {}


@pytest.mark.parametrize("bad, needle", [
    ({"chassis.mass_kg": 1500.0}, "condition 'chassis.mass_kg'"),
    ({"chassis.air_density_kg_m3": 3.0}, "chassis.air_density_kg_m3 = 3.0"),
    ({"sim.ambient_temperature_c": float("nan")}, "sim.ambient_temperature_c = nan"),
    ({"battery.initial_soc_percent": "70"}, "battery.initial_soc_percent = '70'"),
])
def test_bad_conditions_are_refused_naming_the_key(bad, needle):
    with pytest.raises(ValueError, match="expected") as e:
        Drive(cycles.stop(v0_mps=10.0, decel_mps2=2.0), conditions=bad)
    assert needle in str(e.value)


def test_plant_refuses_an_air_density_out_of_range_without_changing_state():
    core = _core("bev-compact", [Drive(_cruise())], 1)
    core.reset_envs()
    before = core.plant.kp["half_rho_cda"].copy()
    with pytest.raises(ValueError, match=r"chassis.air_density_kg_m3 = \[5.0\]"):
        core.plant.reset_envs([0], 0, overrides={"chassis.air_density_kg_m3": [5.0]})
    np.testing.assert_array_equal(core.plant.kp["half_rho_cda"], before)
    assert per_env(core.setup.car.chassis.air_density_kg_m3, 1)[0] > 1.0
