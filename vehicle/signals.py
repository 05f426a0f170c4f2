"""The one signal schema (name, unit, meaning) shared by the plant's logs, sensors, CAN and calibration tools."""

from __future__ import annotations

from dataclasses import dataclass

CORNERS = ("fl", "fr", "rl", "rr")


@dataclass(frozen=True)
class Signal:
    name: str
    unit: str
    meaning: str


def _corner(stem: str, unit: str, meaning: str) -> list[Signal]:
    return [Signal(f"{stem}_{c}_{unit}" if unit else f"{stem}_{c}", unit, f"{meaning} ({c.upper()})")
            for c in CORNERS]


# True plant signals, in the column order the kernel writes them (vehicle.kernels.LOG_*).
LOG_SIGNALS: list[Signal] = [
    Signal("time_s", "s", "simulation time"),
    Signal("speed_mps", "m/s", "vehicle speed over ground"),
    Signal("accel_mps2", "m/s^2", "vehicle acceleration dv/dt"),
    Signal("distance_m", "m", "distance travelled"),
    Signal("elevation_m", "m", "elevation gained since start"),
    Signal("grade", "1", "road grade, rise over run"),
    Signal("target_speed_mps", "m/s", "speed the driver follows"),
    Signal("throttle", "1", "throttle pedal 0..1"),
    Signal("pedal_travel_m", "m", "brake pedal travel"),
    Signal("oem_pressure_front_pa", "Pa", "OEM front circuit pressure"),
    Signal("oem_pressure_rear_pa", "Pa", "OEM rear circuit pressure"),
    *_corner("oem_wheel_pressure", "pa", "OEM wheel-cylinder pressure after the ABS modulator"),
    *_corner("abs_active", "", "ABS modulating this corner's OEM pressure: 1, else 0"),
    *_corner("ehb_request", "pa", "EHB pressure request"),
    *_corner("ehb_pressure", "pa", "EHB achieved pressure"),
    *_corner("wheel_speed", "rad_s", "wheel angular speed"),
    *_corner("slip", "", "longitudinal slip (omega r - v) / max(v, floor)"),
    *_corner("tyre_force", "n", "longitudinal tyre force"),
    *_corner("normal_load", "n", "vertical tyre load"),
    *_corner("drive_torque", "nm", "propulsion torque at the wheel"),
    *_corner("oem_torque", "nm", "OEM caliper brake torque (Eq 3.1)"),
    *_corner("ehb_torque", "nm", "EHB caliper brake torque (Eq 3.1)"),
    *_corner("mu_oem", "", "OEM pad/disc friction coefficient"),
    *_corner("mu_ehb", "", "EHB pad/disc friction coefficient"),
    *_corner("disc_temperature", "c", "mass-weighted mean disc temperature"),
    *_corner("disc_surface_temperature", "c", "contact-weighted disc surface temperature"),
    *_corner("oem_pad_temperature", "c", "OEM pad temperature"),
    *_corner("ehb_pad_temperature", "c", "EHB pad temperature"),
    Signal("engine_torque_nm", "Nm", "engine crankshaft torque"),
    Signal("engine_speed_rad_s", "rad/s", "engine speed"),
    Signal("gear", "1", "engaged gear, 0 = clutch open"),
    # battery-electric drive (propulsion kind "motor"; 0 on a car without one). Signs: motor torque and
    # speed positive forward (T * omega < 0 regenerates); battery current and power positive discharging.
    Signal("motor_torque_nm", "Nm", "traction motor torque at its shaft"),
    Signal("motor_speed_rad_s", "rad/s", "traction motor speed"),
    Signal("motor_max_drive_torque_nm", "Nm", "motor drive torque envelope at the present speed and limits"),
    Signal("motor_max_regen_torque_nm", "Nm", "motor regen torque envelope (magnitude)"),
    Signal("regen_request_nm", "Nm", "host's regen torque request at the motor (braking magnitude)"),
    Signal("battery_voltage_v", "V", "battery terminal voltage"),
    Signal("battery_current_a", "A", "battery current, discharge positive"),
    Signal("battery_power_w", "W", "battery terminal power V*I, discharge positive"),
    Signal("soc_percent", "%", "battery state of charge"),
    Signal("motor_winding_temperature_c", "degC", "traction motor winding temperature"),
    Signal("aux_power_w", "W", "auxiliary load on the battery"),
    Signal("battery_temperature_c", "degC", "lumped traction battery pack temperature"),
]

# Measured signals, as sensors deliver them (noise, quantisation, delay), in vehicle.kernels.MEAS_* order.
MEASURED_SIGNALS: list[Signal] = [
    Signal("vehicle_speed_mps", "m/s", "vehicle speed from the undriven wheel speeds"),
    Signal("longitudinal_accel_mps2", "m/s^2", "accelerometer: dv/dt plus g sin(grade)"),
    Signal("brake_pedal_travel_m", "m", "brake pedal travel potentiometer"),
    Signal("throttle", "1", "accelerator position"),
    Signal("oem_pressure_front_pa", "Pa", "OEM front circuit pressure sensor"),
    Signal("oem_pressure_rear_pa", "Pa", "OEM rear circuit pressure sensor"),
    *_corner("ehb_pressure", "pa", "EHB achieved pressure as the unit reports it"),
    *_corner("wheel_speed", "rad_s", "wheel speed sensor"),
    Signal("engine_torque_nm", "Nm", "engine torque from the engine management"),
    Signal("engine_speed_rad_s", "rad/s", "engine speed"),
    *_corner("torque_wheel", "nm", "torque-measuring wheel (Kistler RoadDyn), hub to rim"),
    # battery-electric drive, as its controllers report on the bus (0 on a car without one)
    Signal("motor_torque_nm", "Nm", "motor torque from the inverter"),
    Signal("motor_speed_rad_s", "rad/s", "motor speed from the resolver"),
    Signal("battery_voltage_v", "V", "battery terminal voltage from the BMS"),
    Signal("battery_current_a", "A", "battery current from the BMS, discharge positive"),
    Signal("soc_percent", "%", "state of charge from the BMS"),
    Signal("motor_winding_temperature_c", "degC", "motor winding temperature sensor"),
    # thesis 2.2: 'the activation of the ABS and ESC units should be monitored'
    Signal("abs_active", "1", "ABS active flag of the ABS/ESC unit: 1 while it modulates any corner, else 0"),
]

# The log table also carries each measured signal as the sensors deliver it, prefixed "meas_".
LOG_SIGNALS += [Signal(f"meas_{s.name}", s.unit, f"measured: {s.meaning}") for s in MEASURED_SIGNALS]

LOG_NAMES = [s.name for s in LOG_SIGNALS]
MEASURED_NAMES = [s.name for s in MEASURED_SIGNALS]
LOG_INDEX = {n: i for i, n in enumerate(LOG_NAMES)}
MEASURED_INDEX = {n: i for i, n in enumerate(MEASURED_NAMES)}
