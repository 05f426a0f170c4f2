"""Batched plant kernels (numba): one implementation of every physical model, N = 1 or N = 4096 alike.

Each env is advanced independently (prange over envs, the step loop inside) so a batch of N gives the same
trajectory per env as N runs of one. Parameters arrive as a record array `kp` (one record per env, fields
in SI units, built by vehicle.plant), state as a record array `st`, plus a few tables shared by all envs.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from .driveline import (
    battery_limits_env,
    battery_step_env,
    inverter_battery_power_env,
    motor_electrical_env,
    motor_limits_env,
    motor_thermal_env,
)
from .signals import LOG_INDEX, LOG_NAMES, MEASURED_INDEX, MEASURED_NAMES
from .thermal import EHB_PAD, MAX_PATCHES, N_NODES, N_SECTORS, OEM_PAD

N_LOG = len(LOG_NAMES)
N_MEAS = len(MEASURED_NAMES)
L_TIME = LOG_INDEX["time_s"]
L_SPEED = LOG_INDEX["speed_mps"]
L_ACCEL = LOG_INDEX["accel_mps2"]
L_DIST = LOG_INDEX["distance_m"]
L_ELEV = LOG_INDEX["elevation_m"]
L_GRADE = LOG_INDEX["grade"]
L_TARGET = LOG_INDEX["target_speed_mps"]
L_THROTTLE = LOG_INDEX["throttle"]
L_PEDAL = LOG_INDEX["pedal_travel_m"]
L_POEM = LOG_INDEX["oem_pressure_front_pa"]
L_PWHEEL = LOG_INDEX["oem_wheel_pressure_fl_pa"]
L_ABS = LOG_INDEX["abs_active_fl"]
L_EHB_REQ = LOG_INDEX["ehb_request_fl_pa"]
L_EHB_P = LOG_INDEX["ehb_pressure_fl_pa"]
L_OMEGA = LOG_INDEX["wheel_speed_fl_rad_s"]
L_SLIP = LOG_INDEX["slip_fl"]
L_FX = LOG_INDEX["tyre_force_fl_n"]
L_FZ = LOG_INDEX["normal_load_fl_n"]
L_TD = LOG_INDEX["drive_torque_fl_nm"]
L_TOEM = LOG_INDEX["oem_torque_fl_nm"]
L_TEHB = LOG_INDEX["ehb_torque_fl_nm"]
L_MU_OEM = LOG_INDEX["mu_oem_fl"]
L_MU_EHB = LOG_INDEX["mu_ehb_fl"]
L_TDISC = LOG_INDEX["disc_temperature_fl_c"]
L_TSURF = LOG_INDEX["disc_surface_temperature_fl_c"]
L_TPAD_OEM = LOG_INDEX["oem_pad_temperature_fl_c"]
L_TPAD_EHB = LOG_INDEX["ehb_pad_temperature_fl_c"]
L_TE = LOG_INDEX["engine_torque_nm"]
L_WE = LOG_INDEX["engine_speed_rad_s"]
L_GEAR = LOG_INDEX["gear"]
L_TM = LOG_INDEX["motor_torque_nm"]
L_WM = LOG_INDEX["motor_speed_rad_s"]
L_TM_DRIVE_MAX = LOG_INDEX["motor_max_drive_torque_nm"]
L_TM_REGEN_MAX = LOG_INDEX["motor_max_regen_torque_nm"]
L_REGEN_REQ = LOG_INDEX["regen_request_nm"]
L_VB = LOG_INDEX["battery_voltage_v"]
L_IB = LOG_INDEX["battery_current_a"]
L_PB = LOG_INDEX["battery_power_w"]
L_SOC = LOG_INDEX["soc_percent"]
L_TWIND = LOG_INDEX["motor_winding_temperature_c"]
L_TBAT = LOG_INDEX["battery_temperature_c"]
L_AUX = LOG_INDEX["aux_power_w"]
L_MEAS = LOG_INDEX["meas_vehicle_speed_mps"]
M_SPEED = MEASURED_INDEX["vehicle_speed_mps"]
M_ACCEL = MEASURED_INDEX["longitudinal_accel_mps2"]
M_PEDAL = MEASURED_INDEX["brake_pedal_travel_m"]
M_THROTTLE = MEASURED_INDEX["throttle"]
M_POEM = MEASURED_INDEX["oem_pressure_front_pa"]
M_EHB = MEASURED_INDEX["ehb_pressure_fl_pa"]
M_OMEGA = MEASURED_INDEX["wheel_speed_fl_rad_s"]
M_TE = MEASURED_INDEX["engine_torque_nm"]
M_WE = MEASURED_INDEX["engine_speed_rad_s"]
M_TW = MEASURED_INDEX["torque_wheel_fl_nm"]
M_TM = MEASURED_INDEX["motor_torque_nm"]
M_WM = MEASURED_INDEX["motor_speed_rad_s"]
M_VB = MEASURED_INDEX["battery_voltage_v"]
M_IB = MEASURED_INDEX["battery_current_a"]
M_SOC = MEASURED_INDEX["soc_percent"]
M_TWIND = MEASURED_INDEX["motor_winding_temperature_c"]
M_ABS = MEASURED_INDEX["abs_active"]

# energy accounts (J), in st.energy_j. Chassis: drive work at the wheels, brake heat (OEM, EHB), tyre slip, air
# drag, rolling resistance; brake networks: heat in, convected. Battery-electric drive (kind "motor", else 0):
# motor shaft work T*omega, reduction gear loss (shaft - drive), motor electrical V*I, copper loss I^2 R,
# inverter loss, auxiliary load, battery terminal V*I, chemical OCV*I and resistive loss (the battery's own
# accounts, vehicle.driveline.battery_step), any power the battery could not deliver at its limits, the terminal
# energy that charged the battery and the regen work at the driven wheels (-drive work where it is negative).
(E_DRIVE, E_BRAKE_OEM, E_BRAKE_EHB, E_TYRE, E_DRAG, E_ROLL, E_HEAT_IN, E_CONVECTED, E_SHAFT, E_DRIVETRAIN,
 E_MOTOR_ELEC, E_COPPER, E_INVERTER, E_AUX, E_BATT_TERMINAL, E_BATT_CHEM, E_BATT_LOSS, E_BATT_UNSERVED,
 E_BATT_CHARGED, E_WHEEL_REGEN) = range(20)
N_ENERGY = 20
PROP_ENGINE, PROP_MOTOR = 0, 1
# OEM ABS modulator, per corner (st.abs_mode): pass the circuit pressure through, dump, hold, build
ABS_OFF, ABS_DUMP, ABS_HOLD, ABS_BUILD = 0, 1, 2, 3
# scratch rows of the step body: 11 corner vectors, chain wheel speeds and OEM pressures, 3 thermal rows
WORK_SHAPE = (16, max(4, N_NODES, MAX_PATCHES))
RAD_PER_RPM = 2.0 * math.pi / 60.0


MAX_GEARS = 8  # gearbox ratios per env record (engine.gear_ratios takes 1 to 8), padded so that every car has one
# record layout: a layout per gear count made each car compile every kernel again (about 3 min)


def kernel_param_dtype() -> np.dtype:
    """Record layout of the per-env kernel parameters (derived from PlantParams by vehicle.plant)."""
    f = "f8"
    fields = [
        ("dt", f), ("mass", f), ("wheelbase", f), ("cg_height", f), ("front_frac", f), ("half_rho_cda", f),
        ("c_roll", f), ("g", f), ("radius", f, (4,)), ("inertia", f, (4,)), ("slip_floor", f),
        ("road", f, (4, 3)),
        ("pedal_max", f), ("rear_knee", f), ("rear_slope", f), ("alpha_oem", f),
        ("oem_gain", f, (4,)), ("ehb_gain", f, (4,)),  # Eq 3.1: torque = gain * mu * pressure
        ("ehb_pmax", f), ("ehb_dead_steps", "i8"), ("alpha_apply", f), ("rate_apply_dt", f),
        ("alpha_release", f), ("rate_release_dt", f), ("ripple_1", f), ("ripple_4", f), ("ripple_f", f),
        ("ripple_pfull", f), ("ripple_phase", f, (4,)),
        ("ehb_mu_peak", f), ("ehb_mu_tpeak", f), ("ehb_mu_curv", f), ("ehb_mu_floor", f),
        ("power_max", f), ("w_idle", f), ("w_max", f), ("final_drive", f), ("eta", f), ("drag0", f),
        ("drag_slope", f), ("w_up", f), ("w_down", f), ("n_gears", "i8"), ("gears", f, (MAX_GEARS,)),
        ("drv_delay", "i8"), ("drv_period_steps", "i8"), ("preview", f), ("k_speed", f), ("k_int", f),
        ("pedal_rate_dt", f), ("throttle_rate_dt", f), ("coast_band", f), ("nominal_gain", f),
        ("sens_period_steps", "i8"), ("tw_delay", f), ("sig_delay", f), ("tw_noise", f), ("p_noise", f),
        ("p_quant", f), ("a_noise", f), ("w_noise", f), ("pedal_quant", f),
        ("thermal_steps", "i8"), ("ambient", f), ("seed", "i8"),
        # propulsion: PROP_ENGINE / PROP_MOTOR, driven axle 0 front / 1 rear; the battery-electric drive
        ("prop_kind", "i8"), ("drive_axle", "i8"), ("m_ratio", f), ("m_eta", f), ("inv_eta", f), ("inv_eta_r", f),
        ("inv_vd", f), ("aux_w", f), ("lift_decel", f), ("fade_v", f),
        # pad friction temperature: disc surface + mu_pad_w (pad - disc surface)
        ("mu_pad_w", f),
        # OEM pad friction: scale * table(T) * max(1 - fade max(T - 20 degC, 0)^2, 0.1) (oem_brake.pad_mu_*)
        ("oem_mu_scale", f), ("oem_mu_fade", f),
        # pad friction vs pressure and sliding speed, per system (pad_mu_load_factor; vehicle.plant)
        ("oem_mu_cp", f), ("oem_mu_pref", f), ("oem_mu_cw", f, (4,)), ("oem_mu_wref", f, (4,)),
        ("ehb_mu_cp", f), ("ehb_mu_pref", f), ("ehb_mu_cw", f, (4,)), ("ehb_mu_wref", f, (4,)),
        # OEM ABS modulator (abs_on 0: none)
        ("abs_on", "i8"), ("abs_period_steps", "i8"), ("abs_dump_slip", f), ("abs_hold_slip", f), ("abs_dump_dt", f),
        ("abs_build_dt", f), ("abs_v_min", f), ("abs_margin", f), ("abs_msr", "i8"),
    ]
    return np.dtype(fields, align=True)


STATE_DTYPE = np.dtype([
    ("t", "f8"), ("step", "i8"), ("x", "f8"), ("v", "f8"), ("a", "f8"), ("z", "f8"),
    ("omega", "f8", (4,)), ("angle", "f8", (4,)), ("gear", "i8"), ("clutch", "f8"),
    ("w_engine", "f8"), ("t_engine", "f8"),
    ("p_oem", "f8", (2,)), ("p_reg", "f8", (4,)), ("p_ehb", "f8", (4,)), ("ehb_req_now", "f8", (4,)),
    ("throttle", "f8"), ("pedal", "f8"), ("integ", "f8"), ("cmd_throttle", "f8"), ("cmd_pedal", "f8"),
    ("h", "f8", (4, N_NODES)), ("temp", "f8", (4, N_NODES)), ("qacc", "f8", (4, 2, N_SECTORS)),
    ("tacc", "f8", (4, N_SECTORS)), ("mu_oem", "f8", (4,)), ("mu_ehb", "f8", (4,)),
    ("energy_j", "f8", (N_ENERGY,)), ("fx", "f8", (4,)), ("fz", "f8", (4,)), ("td", "f8", (4,)),
    ("t_hub", "f8", (4,)), ("t_oem", "f8", (4,)), ("t_ehb", "f8", (4,)), ("slip", "f8", (4,)),
    ("sens_count", "i8"), ("done", "i8"),
    # battery-electric drive (motor and battery state live in the driveline records, see _advance_env)
    ("t_motor", "f8"), ("w_motor", "f8"), ("m_tdmax", "f8"), ("m_trmax", "f8"), ("m_tlift", "f8"),
    ("regen_req_now", "f8"), ("aux_now", "f8"), ("i2_acc", "f8"),
    # OEM wheel-cylinder pressures after the ABS modulator, its per-corner mode and reference speed
    ("p_wheel", "f8", (4,)), ("abs_mode", "i8", (4,)), ("abs_v_ref", "f8"),
    # drag torque control (MSR): 1 while a driven wheel is braked beyond the hold slip (pedal or not)
    ("abs_msr_on", "i8"),
], align=True)


# ---------------------------------------------------------------------------------------------- helpers
@nb.njit(cache=True)
def interp_table(x, xs, ys):
    """Piecewise-linear lookup, constant beyond the ends."""
    n = xs.shape[0]
    if x <= xs[0]:
        return ys[0]
    if x >= xs[n - 1]:
        return ys[n - 1]
    lo = 0
    hi = n - 1
    while hi - lo > 1:
        mid = (lo + hi) >> 1
        if xs[mid] <= x:
            lo = mid
        else:
            hi = mid
    w = xs[hi] - xs[lo]
    if w <= 0.0:
        return ys[hi]
    return ys[lo] + (ys[hi] - ys[lo]) * (x - xs[lo]) / w


@nb.njit(cache=True)
def inverse_table(y, xs, ys):
    """x for a monotonic non-decreasing y(x) table: the smallest x reaching y."""
    n = xs.shape[0]
    if y <= ys[0]:
        return xs[0]
    for i in range(1, n):
        if ys[i] >= y:
            dy = ys[i] - ys[i - 1]
            if dy <= 0.0:
                return xs[i]
            return xs[i - 1] + (xs[i] - xs[i - 1]) * (y - ys[i - 1]) / dy
    return xs[n - 1]


@nb.njit(cache=True)
def temperature_from_enthalpy(h, tt, cc, hh):
    """Invert a piecewise-quadratic specific enthalpy (piecewise-linear c(T)); constant c beyond the ends."""
    n = tt.shape[0]
    if h <= hh[0]:
        return tt[0] + (h - hh[0]) / cc[0]
    for i in range(1, n):
        if h <= hh[i] and tt[i] > tt[i - 1]:
            s = (cc[i] - cc[i - 1]) / (tt[i] - tt[i - 1])
            dh = h - hh[i - 1]
            c0 = cc[i - 1]
            return tt[i - 1] + 2.0 * dh / (c0 + math.sqrt(max(c0 * c0 + 2.0 * s * dh, 0.0)))
    return tt[n - 1] + (h - hh[n - 1]) / cc[n - 1]


@nb.njit(cache=True)
def enthalpy_from_temperature(t, tt, cc, hh):
    n = tt.shape[0]
    if t <= tt[0]:
        return hh[0] + cc[0] * (t - tt[0])
    for i in range(1, n):
        if t <= tt[i] and tt[i] > tt[i - 1]:
            s = (cc[i] - cc[i - 1]) / (tt[i] - tt[i - 1])
            d = t - tt[i - 1]
            return hh[i - 1] + cc[i - 1] * d + 0.5 * s * d * d
    return hh[n - 1] + cc[n - 1] * (t - tt[n - 1])


@nb.njit(cache=True)
def convection_h(x, y, v):
    """Thesis Eq 3.7: h = X + Y sqrt(v) - v, never below X's natural-convection floor of 0."""
    av = abs(v)
    return max(x + y * math.sqrt(av) - av, 0.0)


@nb.njit(cache=True)
def burckhardt(s, c1, c2, c3):
    """mu(s) and d mu / d s of Burckhardt's curve, odd in s."""
    a = abs(s)
    e = math.exp(-c2 * a)
    mu = c1 * (1.0 - e) - c3 * a
    dmu = c1 * c2 * e - c3
    if s < 0.0:
        mu = -mu
    return mu, dmu


@nb.njit(cache=True)
def oem_mu(temp_c, mu_t, mu_v, scale, fade):
    """OEM pad friction: its mu(T) table (thesis 6.3.2) times a level and a fade above 20 degC."""
    d = max(temp_c - 20.0, 0.0)
    return scale * interp_table(temp_c, mu_t, mu_v) * max(1.0 - fade * d * d, 0.1)


@nb.njit(cache=True)
def ehb_mu(temp_c, peak, tpeak, curv, floor):
    """EHB pad friction, parabolic in temperature (thesis 6.3.1)."""
    d = temp_c - tpeak
    return max(peak - curv * d * d, floor)


@nb.njit(cache=True)
def _splitmix_uniform(x):
    x = (x ^ (x >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    x = (x ^ (x >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    x = x ^ (x >> np.uint64(31))
    return (float(x >> np.uint64(11)) + 0.5) / 9007199254740992.0


@nb.njit(cache=True)
def hash_normal(seed, counter, channel):
    """Standard normal from a counter-based hash (splitmix64 + Box-Muller): independent of batch layout."""
    z = np.uint64(seed) * np.uint64(0x9E3779B97F4A7C15) + np.uint64(counter) * np.uint64(0xBF58476D1CE4E5B9) \
        + np.uint64(channel) * np.uint64(0x94D049BB133111EB)
    u1 = _splitmix_uniform(z + np.uint64(0x9E3779B97F4A7C15))
    u2 = _splitmix_uniform(z + np.uint64(0x3C6EF372FE94F82A))
    return math.sqrt(-2.0 * math.log(u1)) * math.cos(2.0 * math.pi * u2)


@nb.njit(cache=True)
def sample(arr, i, t, dt, n):
    """Scenario sample at time t (linear interpolation, held beyond the end)."""
    n = min(n, arr.shape[1])
    x = t / dt
    k = int(x)
    if k >= n - 1:
        return arr[i, n - 1]
    w = x - k
    return arr[i, k] * (1.0 - w) + arr[i, k + 1] * w


# ---------------------------------------------------------------------------------------------- thermal
@nb.njit(cache=True)
def thermal_update(st, kp, i, net_i, period, v_air, scratch):
    """Advance the four corners' networks by one thermal period with the heat accumulated since the last.
    scratch: (>= 3, >= max(N_NODES, MAX_PATCHES)) work space from the caller (no allocation here)."""
    (n_disc, material, mass, conv_a, conv_x, conv_y, n_edges, edge_nodes, edge_g, n_patches, patch_source,
     patch_node, patch_sector, patch_w, g_disc, pad_geom, pad_kmat, ehb_off, mat_t, mat_c, mat_h, kmat_t,
     kmat_k, substeps) = net_i
    amb = kp.ambient
    flow = scratch[0, :N_NODES]
    w_eff = scratch[1, :MAX_PATCHES]
    q_eff = scratch[2, :MAX_PATCHES]
    dts = period / substeps
    for c in range(4):
        ttot = 0.0
        for k in range(N_SECTORS):
            ttot += st.tacc[c, k]
        if ttot <= 0.0:
            ttot = 1.0
        # patch weights and heat: a rotating (pie) patch is in contact for the time its sector is under the pad
        for p in range(n_patches[c]):
            s = patch_source[c, p]
            sec = patch_sector[c, p]
            if sec < 0:
                tot = 0.0
                for k in range(N_SECTORS):
                    tot += st.qacc[c, s, k]
                w_eff[p] = patch_w[i, c, p]
                q_eff[p] = tot * patch_w[i, c, p]
            else:
                k = sec
                if s == 1:
                    k = (sec - ehb_off[i, c]) % N_SECTORS
                w_eff[p] = patch_w[i, c, p] * st.tacc[c, k] / ttot
                q_eff[p] = st.qacc[c, s, k]
        qin = 0.0
        for p in range(n_patches[c]):
            qin += q_eff[p]
        st.energy_j[E_HEAT_IN] += qin
        for _ in range(substeps):
            for j in range(N_NODES):
                flow[j] = 0.0
            for p in range(n_patches[c]):
                s = patch_source[c, p]
                node = patch_node[c, p]
                pad = OEM_PAD + s
                kpad = interp_table(st.temp[c, pad], kmat_t[pad_kmat[c, s]], kmat_k[pad_kmat[c, s]])
                gp = w_eff[p] * pad_geom[i, c, s] * kpad
                gd = w_eff[p] * g_disc[i, c, s]
                qdot = q_eff[p] / period
                if gp + gd <= 0.0:
                    flow[node] += qdot
                    continue
                ti = (qdot + gp * st.temp[c, pad] + gd * st.temp[c, node]) / (gp + gd)
                flow[pad] += gp * (ti - st.temp[c, pad])
                flow[node] += gd * (ti - st.temp[c, node])
            for e in range(n_edges[c]):
                a = edge_nodes[c, e, 0]
                b = edge_nodes[c, e, 1]
                q = edge_g[i, c, e] * (st.temp[c, a] - st.temp[c, b])
                flow[a] -= q
                flow[b] += q
            conv = 0.0
            for j in range(N_NODES):
                if material[c, j] < 0:
                    continue
                hA = conv_a[i, c, j, 0] * convection_h(conv_x[i, c, j, 0], conv_y[i, c, j, 0], v_air) \
                    + conv_a[i, c, j, 1] * convection_h(conv_x[i, c, j, 1], conv_y[i, c, j, 1], v_air)
                q = hA * (st.temp[c, j] - amb)
                flow[j] -= q
                conv += q
            st.energy_j[E_CONVECTED] += conv * dts
            for j in range(N_NODES):
                m = material[c, j]
                if m < 0 or mass[i, c, j] <= 0.0:
                    continue
                st.h[c, j] += flow[j] * dts
                st.temp[c, j] = temperature_from_enthalpy(st.h[c, j] / mass[i, c, j], mat_t[m], mat_c[m], mat_h[m])
        for k in range(N_SECTORS):
            st.tacc[c, k] = 0.0
            st.qacc[c, 0, k] = 0.0
            st.qacc[c, 1, k] = 0.0


@nb.njit(cache=True)
def contact_temperature(st, c, source, net_i, i):
    """Contact-weighted disc temperature under one pad pair (the temperature its friction depends on)."""
    n_patches, patch_source, patch_node, patch_w = net_i[9], net_i[10], net_i[11], net_i[13]
    num = 0.0
    den = 0.0
    for p in range(n_patches[c]):
        if patch_source[c, p] == source:
            w = patch_w[i, c, p]
            num += w * st.temp[c, patch_node[c, p]]
            den += w
    return num / den if den > 0.0 else st.temp[c, 0]


@nb.njit(cache=True)
def pad_friction(st, kp, i, net_i, mu_t, mu_v, pad_weight):
    """Pad friction of both systems at every corner: the OEM pad's mu(T) table (thesis 6.3.2) and the EHB pad's
    parabola (6.3.1) at the temperature the friction follows, T_disc + pad_weight (T_pad - T_disc), T_disc the
    contact-weighted disc surface under that pad."""
    for c in range(4):
        axle = c // 2
        t_disc = contact_temperature(st, c, 0, net_i, i)
        t_f = t_disc + pad_weight * (st.temp[c, OEM_PAD] - t_disc)
        st.mu_oem[c] = oem_mu(t_f, mu_t[axle], mu_v[axle], kp.oem_mu_scale, kp.oem_mu_fade)
        t_disc = contact_temperature(st, c, 1, net_i, i)
        st.mu_ehb[c] = ehb_mu(t_disc + pad_weight * (st.temp[c, EHB_PAD] - t_disc), kp.ehb_mu_peak,
                              kp.ehb_mu_tpeak, kp.ehb_mu_curv, kp.ehb_mu_floor)


@nb.njit(cache=True)
def update_friction(st, kp, i, net_i, mu_t, mu_v):
    """The thesis software's friction estimate (4.3.1): mu from the disc surface temperature alone."""
    pad_friction(st, kp, i, net_i, mu_t, mu_v, 0.0)


@nb.njit(cache=True)
def update_friction_all(state, kp, net, mu_t, mu_v, idx):
    for i in idx:
        update_friction(state[i], kp[i], i, net, mu_t, mu_v)


# ---------------------------------------------------------------------------------------------- engine
@nb.njit(cache=True)
def engine_full_torque(w, kp, torque_rpm, torque_nm):
    if w >= kp.w_max:
        return 0.0
    tq = interp_table(w / RAD_PER_RPM, torque_rpm, torque_nm)
    return min(tq, kp.power_max / max(w, 1.0))


@nb.njit(cache=True)
def engine_drag(w, kp):
    return kp.drag0 + kp.drag_slope * (w / RAD_PER_RPM) / 1000.0


# ---------------------------------------------------------------------------------------------- motor
@nb.njit(cache=True)
def motor_command(st, kp, mp, ms, bs, ml, w_m, wheel_speed_mps, throttle, ext_regen_nm, aux_w, neutral, regen_off=0):
    """Motor torque (Nm, positive forward) of the battery-electric drive; also stores its envelope in `st`.

    Envelope: vehicle.driveline.motor_limits_env at the motor speed, the battery's open-circuit voltage, the
    winding's thermal current limit and the battery power limits seen through the inverter (the auxiliary
    load is served first: drive <= (P_discharge - P_aux) eta, regen <= (P_charge + P_aux) / eta). Rolling
    backwards counts as stall for the forward (drive) limit. The accelerator maps like the engine's closed
    throttle: T = throttle * T_drive_max - (1 - throttle) * T_lift, where T_lift is the lift-off regen for
    regen_lift_off_decel_mps2 (motor braking force = mass * decel), faded linearly to zero below
    regen_fade_speed_mps; a host's regen request (>= 0, braking torque at the motor) adds to it and the
    sum saturates at the motor's regen limit. Regen opposes the rotation. In neutral only the host acts.
    regen_off 1: no regen at all (the ESC suspends it while the ABS acts on the driven axle or a driven wheel
    slips beyond the ABS hold slip, as MSR lifts an engine's drag torque; Reif 2014, ESP).
    """
    ocv = bs.open_circuit_voltage_v
    p_drive = max(bs.discharge_power_limit_w - aux_w, 0.0) * kp.inv_eta
    p_regen = (bs.charge_power_limit_w + aux_w) / kp.inv_eta_r
    motor_limits_env(mp, max(w_m, 0.0), ocv, ms.thermal_current_limit_a, p_drive, p_regen, ml)
    t_fwd = ml.max_drive_torque_nm
    if w_m < 0.0:
        motor_limits_env(mp, w_m, ocv, ms.thermal_current_limit_a, p_drive, p_regen, ml)
    t_reg_max = ml.max_regen_torque_nm
    r_d = kp.radius[2 * kp.drive_axle]
    fade = min(abs(wheel_speed_mps) / kp.fade_v, 1.0)
    t_lift = min(kp.mass * kp.lift_decel * r_d * kp.m_eta / kp.m_ratio * fade, t_reg_max)
    st.m_tdmax = t_fwd
    st.m_trmax = t_reg_max
    st.m_tlift = t_lift
    drive = 0.0
    lift = 0.0
    if neutral == 0:
        drive = throttle * t_fwd
        lift = (1.0 - throttle) * t_lift
    regen = 0.0 if regen_off == 1 else min(lift + max(ext_regen_nm, 0.0), t_reg_max)
    return drive - regen if w_m >= 0.0 else drive + regen


# ---------------------------------------------------------------------------------------------- emulation chain
# The thesis's chain software per env (vehicle.chain hosts it); here so the plant loop can call it every chain
# period without leaving compiled code.
MAX_MOTORS = 2

# chain energy accounts (J), in ChainState.acc_j. The emulated car's books (regen_env.reward.consumed_energy_j):
# battery out - battery in + what the battery could not deliver + propulsion the emulated motor did not give
# (the engine's share when hybrid_share < 1, and any demand beyond the motor's drive limit) booked as battery
# energy at booked_propulsion_efficiency. Closure each step: motor electrical + inverter loss + auxiliary =
# battery out - battery in + unserved - refused charge.
(A_MOTOR_MECH_DRIVE, A_MOTOR_MECH_REGEN, A_COPPER, A_INVERTER, A_AUX, A_BATTERY_OUT, A_BATTERY_IN, A_DISTANCE,
 A_OEM_BRAKE, A_EHB_BRAKE, A_MOTOR_ELEC, A_BATTERY_UNSERVED, A_CHARGE_REFUSED, A_PROP_BOOKED_WHEEL,
 A_PROP_BOOKED) = range(15)
N_ACC = 15
ACCOUNT_NAMES = ("motor_drive_work", "motor_regen_work", "copper_loss", "inverter_loss", "auxiliary",
                 "battery_out", "battery_in", "distance_m", "oem_brake_heat", "ehb_brake_heat",
                 "motor_electrical", "battery_unserved", "charge_refused", "propulsion_booked_wheel",
                 "propulsion_booked")


CHAIN_PARAM_DTYPE = np.dtype([
    ("ambient", "f8"), ("ehb_mu_peak", "f8"), ("ehb_mu_tpeak", "f8"), ("ehb_mu_curv", "f8"), ("ehb_mu_floor", "f8"),
    ("oem_gain", "f8", (4,)), ("ehb_gain", "f8", (4,)), ("ehb_pmax", "f8"), ("gear", "f8"), ("inertia", "f8"),
    ("share", "f8"), ("aux_w", "f8"), ("w_min", "f8"), ("eta", "f8"), ("eta_r", "f8"), ("inv_vd", "f8"),
    ("n_motors", "i8"),
    ("corner_motor", "i8", (4,)), ("corner_share", "f8", (4,)), ("thermal_every", "i8"),
    ("book_eta", "f8"), ("ehb_actuates", "i8"),  # booked propulsion efficiency; 1: the EHB gives the regen
    ("regen_rise", "f8"),  # N m/s at the wheels per motor: rise limit of the regen given; 0: none
    ("oem_mu_scale", "f8"), ("oem_mu_fade", "f8"),  # the chain's OEM friction belief (kernel_param_dtype)
], align=True)

CHAIN_STATE_DTYPE = np.dtype([
    ("h", "f8", (4, N_NODES)), ("temp", "f8", (4, N_NODES)), ("qacc", "f8", (4, 2, N_SECTORS)),
    ("tacc", "f8", (4, N_SECTORS)), ("mu_oem", "f8", (4,)), ("mu_ehb", "f8", (4,)),
    ("energy_j", "f8", (N_ENERGY,)), ("acc_j", "f8", (N_ACC,)), ("count", "i8"),
    ("t_oem", "f8", (4,)), ("t_ehb", "f8", (4,)), ("p_req", "f8", (4,)),
    ("t_prop_wheel", "f8"), ("w_wheel_prev", "f8", (MAX_MOTORS,)),
    ("motor_torque", "f8", (MAX_MOTORS,)), ("motor_speed", "f8", (MAX_MOTORS,)),
    ("wheel_torque", "f8", (MAX_MOTORS,)), ("regen_available", "f8", (MAX_MOTORS,)),
    ("motor_current", "f8", (MAX_MOTORS,)), ("field_factor", "f8", (MAX_MOTORS,)),
    ("regen_wheel", "f8", (MAX_MOTORS,)),  # regen given at the wheels on top of the propulsion demand (>= 0)
], align=True)


@nb.njit(cache=True)
def _chain_env(i, cs, ckp, mp, ms, ml, me, bp, bs, soc_t, ocv_t, net, mu_t, mu_v, speed, omega, p_oem,
               t_engine, w_engine, regen_req, dt, scratch):
    nm = ckp.n_motors
    # Fig 25: OEM brake torque from the OEM pressures with the chain's friction estimate (Eq 3.1)
    for c in range(4):
        cs.t_oem[c] = ckp.oem_gain[c] * cs.mu_oem[c] * p_oem[c // 2]
        cs.p_req[c] = 0.0
        cs.t_ehb[c] = 0.0
    # 4.9, Eq 4.3: wheel propulsion torque from engine torque and speeds; hybridisation share to the motors
    w_w = 0.5 * (omega[0] + omega[1])
    t_w = 0.0
    if w_w > ckp.w_min and t_engine > 0.0:
        t_w = t_engine * w_engine / w_w
    cs.t_prop_wheel = t_w
    # battery limits seen through the inverter (4.6.3, 4.7); battery_step_env refreshed them for this step
    v_sup = bs.open_circuit_voltage_v
    drive_lim = bs.discharge_power_limit_w * ckp.eta / nm
    regen_lim = bs.charge_power_limit_w / ckp.eta / nm
    p_batt = 0.0
    for m in range(nm):
        w_m_wheel = 0.0
        cnt = 0
        for c in range(4):
            if ckp.corner_motor[c] == m:
                w_m_wheel += omega[c]
                cnt += 1
        w_m_wheel /= max(cnt, 1)
        # 4.5 inertia model: inertial torque plus the desired torque. The propulsion demand first, within the
        # motor's limits; the regen request then lowers the motor torque from there, so that regen under
        # propulsion nets against the drive torque as in an electric car instead of being credited as a charge
        alpha = (w_m_wheel - cs.w_wheel_prev[m]) / dt if cs.count > 0 else 0.0
        cs.w_wheel_prev[m] = w_m_wheel
        demand = t_w / nm + ckp.inertia * alpha
        w_motor = w_m_wheel * ckp.gear
        lim = ml[i, m]
        motor_limits_env(mp, w_motor, v_sup, ms[i, m].thermal_current_limit_a, drive_lim, regen_lim, lim)
        t_prop = min(max((demand - (1.0 - ckp.share) * t_w / nm) / ckp.gear, -lim.max_regen_torque_nm),
                     lim.max_drive_torque_nm)
        t_motor = max(t_prop - regen_req[i, m] / ckp.gear, -lim.max_regen_torque_nm)
        r_wheel = (t_prop - t_motor) * ckp.gear
        # motor controller torque-demand gradient limit (US 11177760 B2): the regen given rises at most
        # regen_rise per second from what it gave last period; it falls freely (ramp-outs stay immediate)
        if ckp.regen_rise > 0.0 and r_wheel > cs.regen_wheel[m] + ckp.regen_rise * dt:
            r_wheel = cs.regen_wheel[m] + ckp.regen_rise * dt
            t_motor = t_prop - r_wheel / ckp.gear
        # 4.8.1 saturation and 4.3 brake model on the thesis car: the EHB gives the regen (Eq 3.1 with the
        # chain's friction estimate, at most the EHB's pressure); the motor is booked with what it gave
        if ckp.ehb_actuates == 1:
            r_given = 0.0
            for c in range(4):
                if ckp.corner_motor[c] == m:
                    g = ckp.ehb_gain[c] * cs.mu_ehb[c]
                    p = r_wheel * ckp.corner_share[c] / g if g > 0.0 else 0.0
                    p = min(max(p, 0.0), ckp.ehb_pmax)
                    cs.p_req[c] = p
                    cs.t_ehb[c] = p * g
                    r_given += p * g
            if r_given < r_wheel:
                r_wheel = r_given
                t_motor = t_prop - r_wheel / ckp.gear
        # propulsion the emulated motor did not give, booked at the stated efficiency (see the accounts above)
        booked = max(demand - t_prop * ckp.gear, 0.0) * max(w_m_wheel, 0.0) * dt
        cs.acc_j[A_PROP_BOOKED_WHEEL] += booked
        cs.acc_j[A_PROP_BOOKED] += booked / ckp.book_eta
        el = me[i, m]
        motor_electrical_env(mp, t_motor, w_motor, v_sup, el)
        pb = inverter_battery_power_env(ckp.eta, ckp.eta_r, ckp.inv_vd, el.electrical_power_w, el.current_a)
        p_batt += pb
        cs.acc_j[A_MOTOR_ELEC] += el.electrical_power_w * dt
        cs.acc_j[A_INVERTER] += (pb - el.electrical_power_w) * dt
        cs.acc_j[A_COPPER] += el.copper_loss_w * dt
        mech = t_motor * w_motor * dt
        if mech >= 0.0:
            cs.acc_j[A_MOTOR_MECH_DRIVE] += mech
        else:
            cs.acc_j[A_MOTOR_MECH_REGEN] -= mech
        motor_thermal_env(mp, ms[i, m], el.current_a, ckp.ambient, dt)
        cs.motor_torque[m] = t_motor
        cs.motor_speed[m] = w_motor
        cs.wheel_torque[m] = t_motor * ckp.gear
        cs.regen_wheel[m] = r_wheel
        cs.regen_available[m] = lim.max_regen_torque_nm * ckp.gear
        cs.motor_current[m] = el.current_a
        cs.field_factor[m] = el.field_factor
    p_batt += ckp.aux_w
    cs.acc_j[A_AUX] += ckp.aux_w * dt
    battery_step_env(bp, bs, soc_t, ocv_t, p_batt, dt, ckp.ambient)
    if bs.delivered_power_w >= 0.0:
        cs.acc_j[A_BATTERY_OUT] += bs.delivered_power_w * dt
    else:
        cs.acc_j[A_BATTERY_IN] -= bs.delivered_power_w * dt
    short = (p_batt - bs.delivered_power_w) * dt  # > 0: a draw the battery could not serve at its limits
    if short >= 0.0:
        cs.acc_j[A_BATTERY_UNSERVED] += short
    else:
        cs.acc_j[A_CHARGE_REFUSED] -= short
    cs.acc_j[A_DISTANCE] += abs(speed) * dt
    # chain thermal model input (Eq 3.2); the chain cannot see the disc angle, so heat spreads over sectors
    for c in range(4):
        wc = abs(omega[c])
        q_oem = cs.t_oem[c] * wc * dt
        q_ehb = cs.t_ehb[c] * wc * dt
        cs.acc_j[A_OEM_BRAKE] += q_oem
        cs.acc_j[A_EHB_BRAKE] += q_ehb
        for k in range(N_SECTORS):
            cs.qacc[c, 0, k] += q_oem / N_SECTORS
            cs.qacc[c, 1, k] += q_ehb / N_SECTORS
            cs.tacc[c, k] += dt / N_SECTORS
    cs.count += 1
    if cs.count % ckp.thermal_every == 0:
        thermal_update(cs, ckp, i, net, ckp.thermal_every * dt, speed, scratch)
        update_friction(cs, ckp, i, net, mu_t, mu_v)


@nb.njit(cache=True)
def chain_on_measured(i, cs, ckp, mp, ms, ml, me, bp, bs, soc_t, ocv_t, net, mu_t, mu_v, meas, omega, p_oem,
                      regen_req, dt, scratch):
    """One chain period of env i on its row of the measured-signal array (MEASURED_SIGNALS order)."""
    for c in range(4):
        omega[c] = meas[i, M_OMEGA + c]
    p_oem[0] = meas[i, M_POEM]
    p_oem[1] = meas[i, M_POEM + 1]
    _chain_env(i, cs, ckp, mp, ms, ml, me, bp, bs, soc_t, ocv_t, net, mu_t, mu_v, meas[i, M_SPEED], omega, p_oem,
               meas[i, M_TE], meas[i, M_WE], regen_req, dt, scratch)


# ---------------------------------------------------------------------------------------------- plant stages
# One physics step of one env, in the order _advance_env calls them. Each stage is its own njit function; LLVM
# inlines them when it links the caller (numba's IR-level inline="always" gave the same code at 2.4x the cold
# compile time); arrays of shape (4,) are per-corner scratch rows from the caller.
@nb.njit(cache=True)
def _chain_period(i, kp, chn, c_net, meas, ext_req, regen_req, c_omega, c_poem, tscratch):
    """Thesis 4.1, fig. 25: one period of the emulation chain on this env's sensors; its requests drive the EHB
    (the thesis car) or, on a battery-electric car, the traction motor."""
    (c_st, c_kp, c_mp, c_ms, c_ml, c_me, c_bp, c_bs, c_soc, c_ocv, c_mut, c_muv, c_regen, c_dt, c_steps) = chn
    cs = c_st[i]
    chain_on_measured(i, cs, c_kp[i], c_mp[i], c_ms, c_ml, c_me, c_bp[i], c_bs[i], c_soc, c_ocv, c_net,
                      c_mut, c_muv, meas, c_omega, c_poem, c_regen, c_dt, tscratch)
    if kp.prop_kind == PROP_MOTOR:  # a battery-electric car: the regen request goes to its motor
        t_regen = 0.0
        for mo in range(c_kp[i].n_motors):
            t_regen += max(-cs.wheel_torque[mo], 0.0)
        regen_req[i] = t_regen / kp.m_ratio
        for c in range(4):
            ext_req[i, c] = 0.0
    else:  # the thesis car: the EHB emulates it
        for c in range(4):
            ext_req[i, c] = cs.p_req[c]


@nb.njit(cache=True)
def _driver_commands(i, st, kp, t, v, cos_th, sin_th, mode, is_motor, srow, sdt, scn, sc_speed, sc_pedal,
                     sc_throttle, pedal_x, pedal_y, torque_rpm, torque_nm):
    """Thesis ch. 2 / 7 use-case driver, once per driver period: replays recorded pedals (mode 1) or follows the
    target speed trace with preview and an integral term, braking through the inverse pedal map."""
    if mode == 1:
        st.cmd_pedal = sample(sc_pedal, srow, t, sdt, scn)
        st.cmd_throttle = sample(sc_throttle, srow, t, sdt, scn)
        return
    m = kp.mass
    g = kp.g
    preview_s = kp.preview
    v_now = sample(sc_speed, srow, t, sdt, scn)
    v_ahead = sample(sc_speed, srow, t + preview_s, sdt, scn)
    err = v_now - v
    st.integ = min(max(st.integ + err * kp.drv_period_steps * kp.dt, -2.0), 2.0)
    a_des = (v_ahead - v) / max(preview_s, 0.2) * kp.k_speed + kp.k_int * st.integ
    f_res = kp.half_rho_cda * v * abs(v) + kp.c_roll * m * g * cos_th + m * g * sin_th
    a_res = f_res / m
    thr = 0.0
    ped = 0.0
    if v_ahead < 0.05 and v < 0.3:
        ped = inverse_table(2.0e6, pedal_x, pedal_y)  # hold the car at rest
        st.integ = 0.0
    elif is_motor:
        # one-pedal: the accelerator spans lift-off regen (0) to full drive (1); the brake pedal takes what the
        # lift-off regen cannot
        r_d = kp.radius[2 * kp.drive_axle]
        f_need = (a_des + a_res) * m
        f_drive = st.m_tdmax * kp.m_ratio * kp.m_eta / r_d
        f_lift = st.m_tlift * kp.m_ratio / kp.m_eta / r_d
        if f_need >= -f_lift:
            if f_drive + f_lift > 1.0:
                thr = min(max((f_need + f_lift) / (f_drive + f_lift), 0.0), 1.0)
        elif f_need < -f_lift - kp.coast_band * m:
            ped = inverse_table(-(f_need + f_lift) / m / kp.nominal_gain, pedal_x, pedal_y)
    elif a_des + a_res > 0.0:
        wgear = kp.gears[max(st.gear, 1) - 1] * kp.final_drive
        w_e = max(st.w_engine, kp.w_idle)
        t_avail = engine_full_torque(w_e, kp, torque_rpm, torque_nm) * wgear * kp.eta
        f_need = (a_des + a_res) * m
        if t_avail > 1.0:
            thr = min(max(f_need * kp.radius[0] / t_avail, 0.0), 1.0)
    elif a_des + a_res < -kp.coast_band:
        p_need = -(a_des + a_res) / kp.nominal_gain
        ped = inverse_table(p_need, pedal_x, pedal_y)
    st.cmd_throttle = thr
    st.cmd_pedal = min(ped, kp.pedal_max)


@nb.njit(cache=True)
def _driver_pedals(i, st, kp, stp, mode, drv_buf):
    """The driver's commands reach the pedals drv_delay driver periods later (reaction time), then move at the
    pedals' rate limits; recorded pedals (mode 1) are applied as they are."""
    kd = drv_buf.shape[2]
    period = stp // kp.drv_period_steps
    k = period % kd
    drv_buf[i, 0, k] = st.cmd_throttle
    drv_buf[i, 1, k] = st.cmd_pedal
    delay = kp.drv_delay if mode == 0 else 0
    kdel = (period - delay) % kd
    if period < delay:
        thr_t = 0.0
        ped_t = st.pedal
    else:
        thr_t = drv_buf[i, 0, kdel]
        ped_t = drv_buf[i, 1, kdel]
    if mode == 1:
        st.throttle = thr_t
        st.pedal = ped_t
    else:
        rp = kp.pedal_rate_dt * kp.drv_period_steps
        rt = kp.throttle_rate_dt * kp.drv_period_steps
        st.pedal = min(max(ped_t, st.pedal - rp), st.pedal + rp)
        st.throttle = min(max(thr_t, st.throttle - rt), st.throttle + rt)


@nb.njit(cache=True)
def _gearbox(st, kp, is_motor, neutral):
    """Shift by engine speed thresholds (the battery-electric drive has one fixed reduction: gear 1, 0 in
    neutral)."""
    ax = kp.drive_axle
    if is_motor:
        st.gear = 0 if neutral == 1 else 1
    elif neutral == 1:
        st.gear = 0
    else:
        gi = max(st.gear, 1)
        w_wh = 0.5 * (st.omega[2 * ax] + st.omega[2 * ax + 1])
        w_e_wh = w_wh * kp.gears[gi - 1] * kp.final_drive
        if w_e_wh > kp.w_up and gi < kp.n_gears:
            gi += 1
        elif w_e_wh < kp.w_down and gi > 1:
            gi -= 1
        st.gear = gi


@nb.njit(cache=True)
def _propulsion(i, st, kp, t, is_motor, neutral, srow, sdt, scn, sc_aux, regen_req, mp, ms, bs, ml, torque_rpm,
                torque_nm):
    """Propulsion torque at the driven axle (thesis 4.9): the engine through gearbox and clutch, or the
    battery-electric drive's motor through its reduction. Returns (axle torque, motor torque, motor speed,
    auxiliary load); the open differential splits the axle torque equally."""
    ax = kp.drive_axle
    td_axle = 0.0
    w_e = 0.0
    te = 0.0
    t_m = 0.0
    w_m = 0.0
    aux = 0.0
    if is_motor:
        st.clutch = 1.0 if neutral == 0 else 0.0
        w_drv = 0.5 * (st.omega[2 * ax] + st.omega[2 * ax + 1])
        w_m = w_drv * kp.m_ratio
        aux = kp.aux_w + sample(sc_aux, srow, t, sdt, scn)
        ext = regen_req[i]
        regen_off = 1 if _msr_lifts(st, kp) else 0
        t_m = motor_command(st, kp, mp, ms, bs, ml, w_m, w_drv * kp.radius[2 * ax], st.throttle, ext, aux, neutral,
                            regen_off)
        st.regen_req_now = ext
        st.aux_now = aux
        td_axle = t_m * kp.m_ratio * (kp.m_eta if t_m * w_m >= 0.0 else 1.0 / kp.m_eta)
    elif st.gear > 0:
        ratio = kp.gears[st.gear - 1] * kp.final_drive
        w_e_wh = 0.5 * (st.omega[2 * ax] + st.omega[2 * ax + 1]) * ratio
        if w_e_wh >= kp.w_idle:
            st.clutch = 1.0
            w_e = w_e_wh
            te = st.throttle * engine_full_torque(w_e, kp, torque_rpm, torque_nm) \
                - (1.0 - st.throttle) * engine_drag(w_e, kp)
            if te < 0.0 and _msr_lifts(st, kp):
                te = 0.0  # engine drag torque control (MSR)
        elif st.throttle > 0.0:  # slipping clutch at launch
            st.clutch = 0.5
            w_e = kp.w_idle * 1.5
            te = st.throttle * engine_full_torque(w_e, kp, torque_rpm, torque_nm)
        else:
            st.clutch = 0.0
            w_e = kp.w_idle
            te = 0.0
        td_axle = te * ratio * (kp.eta if te >= 0.0 else 1.0 / kp.eta)
    else:
        st.clutch = 0.0
        w_e = kp.w_idle
        te = 0.0
    st.w_engine = w_e
    st.t_engine = te
    return td_axle, t_m, w_m, aux


@nb.njit(cache=True)
def _msr_lifts(st, kp):
    """Whether the ESC lifts the engine's drag or the motor's regen now (MSR, `abs.engine_drag_control`): while
    the ABS acts on a driven wheel, or a driven wheel slips beyond the hold slip (st.abs_msr_on)."""
    ax = kp.drive_axle
    return kp.abs_msr == 1 and (st.abs_mode[2 * ax] != ABS_OFF or st.abs_mode[2 * ax + 1] != ABS_OFF
                                or st.abs_msr_on == 1)


@nb.njit(cache=True)
def _abs_control(st, kp):
    """OEM ABS controller, once per control period (thesis 2.2; slip-threshold logic of Bosch-type ABS, Reif
    2014): the reference speed is the fastest wheel's (not counting driven wheels under drive torque), falling
    no faster than the accelerometer's deceleration plus a margin; per corner, dump beyond the dump slip, hold
    beyond the hold slip, else build back towards the driver's pressure, and leave control once the wheel
    pressure is back at it. Off below the minimum speed. Also the MSR flag (st.abs_msr_on), see below."""
    period = kp.abs_period_steps * kp.dt
    v_wheels = 0.0
    for c in range(4):
        if st.td[c] > 0.0:
            continue  # a driven wheel under drive torque may spin: it does not tell the car's speed
        v_wheels = max(v_wheels, st.omega[c] * kp.radius[c])
    v_ref = max(v_wheels, st.abs_v_ref + (min(st.a, 0.0) - kp.abs_margin) * period)
    st.abs_v_ref = v_ref
    # MSR (Reif 2014, ESP): engine drag or regen braking a driven wheel beyond the hold slip is lifted, with or
    # without the pedal, until its slip is back under half the hold slip
    msr = 0
    if v_ref >= kp.abs_v_min:
        for c in range(2 * kp.drive_axle, 2 * kp.drive_axle + 2):
            s = (st.omega[c] * kp.radius[c] - v_ref) / v_ref
            if s < -kp.abs_hold_slip or (st.abs_msr_on == 1 and s < -0.5 * kp.abs_hold_slip):
                msr = 1
    st.abs_msr_on = msr
    for c in range(4):
        p_circuit = st.p_oem[c // 2]
        if v_ref < kp.abs_v_min or p_circuit <= 0.0:
            st.abs_mode[c] = ABS_OFF
            continue
        slip = (st.omega[c] * kp.radius[c] - v_ref) / v_ref
        if slip < -kp.abs_dump_slip:
            st.abs_mode[c] = ABS_DUMP
        elif st.abs_mode[c] == ABS_OFF:
            continue
        elif slip < -kp.abs_hold_slip:
            st.abs_mode[c] = ABS_HOLD
        elif st.p_wheel[c] >= p_circuit:
            st.abs_mode[c] = ABS_OFF
        else:
            st.abs_mode[c] = ABS_BUILD


@nb.njit(cache=True)
def _abs_modulator(st, kp):
    """OEM hydraulic modulator, every physics step: each corner's wheel pressure follows its circuit (ABS off),
    falls at the dump gradient, holds, or rises at the pulsed build gradient, never above its circuit."""
    for c in range(4):
        p_circuit = st.p_oem[c // 2]
        mode = st.abs_mode[c]
        p = st.p_wheel[c]
        if mode == ABS_OFF:
            p = p_circuit
        elif mode == ABS_DUMP:
            p = max(p - kp.abs_dump_dt, 0.0)
        elif mode == ABS_BUILD:
            p = p + kp.abs_build_dt
        st.p_wheel[c] = min(p, p_circuit)


@nb.njit(cache=True)
def _oem_hydraulics(st, kp, stp, pedal_x, pedal_y):
    """OEM brake hydraulics (thesis 5.3.2, fig. 74 pedal map): front pressure from pedal travel with its dead
    travel, the rear proportioning valve's knee, and a first-order line lag per axle; then the ABS modulator
    between each circuit and its wheels."""
    pf_target = interp_table(st.pedal, pedal_x, pedal_y)
    if pf_target <= kp.rear_knee:
        pr_target = pf_target
    else:
        pr_target = kp.rear_knee + kp.rear_slope * (pf_target - kp.rear_knee)
    st.p_oem[0] += (pf_target - st.p_oem[0]) * kp.alpha_oem
    st.p_oem[1] += (pr_target - st.p_oem[1]) * kp.alpha_oem
    if kp.abs_on == 1 and stp % kp.abs_period_steps == 0:
        _abs_control(st, kp)
    _abs_modulator(st, kp)


@nb.njit(cache=True)
def _ehb_actuator(i, st, kp, stp, t, ext_req, sc_ehb, srow, sdt, scn, ehb_buf):
    """EHB unit (thesis 5.3, 6.4.1-6.4.2): dead time, saturation, rate-limited first-order apply and release,
    and its regulation ripple (a triangle, larger when it regulates one corner than four)."""
    ke = ehb_buf.shape[2]
    kb = stp % ke
    n_regulating = 0
    for c in range(4):
        req = ext_req[i, c]
        if sc_ehb.shape[2] == 4:
            req += sample(sc_ehb[:, :, c], srow, t, sdt, scn)
        ehb_buf[i, c, kb] = req
        st.ehb_req_now[c] = req
    for c in range(4):
        if stp >= kp.ehb_dead_steps:
            r = ehb_buf[i, c, (stp - kp.ehb_dead_steps) % ke]
        else:
            r = 0.0
        r = min(max(r, 0.0), kp.ehb_pmax)
        p = st.p_reg[c]
        if r > p:
            p = min(p + min((r - p) * kp.alpha_apply, kp.rate_apply_dt), r)
        else:
            p = max(p - min((p - r) * kp.alpha_release, kp.rate_release_dt), r)
        st.p_reg[c] = p
        if r > 2.0e4:
            n_regulating += 1
    amp = kp.ripple_1
    if n_regulating > 1:
        amp = kp.ripple_1 + (kp.ripple_4 - kp.ripple_1) * (n_regulating - 1) / 3.0
    for c in range(4):
        p = st.p_reg[c]
        rip = 0.0
        if n_regulating > 0 and p > 2.0e4:
            ph = (kp.ripple_f * t + kp.ripple_phase[c]) % 1.0
            tri = 4.0 * ph - 1.0 if ph < 0.5 else 3.0 - 4.0 * ph  # triangle -1..1
            rip = amp * min(p / kp.ripple_pfull, 1.0) * tri
        st.p_ehb[c] = min(max(p + rip, 0.0), kp.ehb_pmax)


@nb.njit(cache=True)
def pad_mu_load_factor(p_pa, w_rad_s, cp, pref, cw, wref):
    """Pad friction's factor on its mu(T): 1 + c_p (p - p_ref) + c_v (|omega| r_eff - v_ref), clipped to 0.2 .. 2
    (pressure and sliding speed; Eriksson and Jacobson, Tribol. Int. 33 (2000); cw = c_v r_eff, wref = v_ref/r_eff)."""
    return min(max(1.0 + cp * (p_pa - pref) + cw * (abs(w_rad_s) - wref), 0.2), 2.0)


@nb.njit(cache=True)
def _brake_capacity(st, kp, c):
    """Thesis Eq 3.1: the torque each brake system at corner c can give now, gain * mu * pressure (OEM at its
    wheel cylinder, after the ABS; EHB), mu its mu(T) times its pressure and sliding-speed factor."""
    p_oem, p_ehb, w = st.p_wheel[c], st.p_ehb[c], st.omega[c]
    cap_oem = kp.oem_gain[c] * st.mu_oem[c] * p_oem * pad_mu_load_factor(p_oem, w, kp.oem_mu_cp, kp.oem_mu_pref,
                                                                          kp.oem_mu_cw[c], kp.oem_mu_wref[c])
    cap_ehb = kp.ehb_gain[c] * st.mu_ehb[c] * p_ehb * pad_mu_load_factor(p_ehb, w, kp.ehb_mu_cp, kp.ehb_mu_pref,
                                                                          kp.ehb_mu_cw[c], kp.ehb_mu_wref[c])
    return cap_oem, cap_ehb


@nb.njit(cache=True)
def _wheel_loads(st, kp, cos_th, sin_th, fz_n):
    """Static axle loads with longitudinal load transfer from the last step's acceleration, split equally
    left/right."""
    m = kp.mass
    g = kp.g
    fz_front_axle = m * g * cos_th * kp.front_frac - m * (st.a + g * sin_th) * kp.cg_height / kp.wheelbase
    fz_total = m * g * cos_th
    fz_front_axle = min(max(fz_front_axle, 0.0), fz_total)
    fz_n[0] = 0.5 * fz_front_axle
    fz_n[1] = fz_n[0]
    fz_n[2] = 0.5 * (fz_total - fz_front_axle)
    fz_n[3] = fz_n[2]


@nb.njit(cache=True)
def _tyre(st, kp, c, v, fz_c):
    """Longitudinal tyre force of corner c (Burckhardt's curve of the road's coefficients) at the slip
    (omega r - v) / max(|v|, slip floor), clipped to +-1. Returns (slip, force, d force / d v): the
    linearisation the implicit chassis step uses (0 where the slip is clipped)."""
    den = max(abs(v), kp.slip_floor)
    s = (st.omega[c] * kp.radius[c] - v) / den
    clipped = False
    if s > 1.0:
        s = 1.0
        clipped = True
    elif s < -1.0:
        s = -1.0
        clipped = True
    mu, dmu = burckhardt(s, kp.road[c, 0], kp.road[c, 1], kp.road[c, 2])
    return s, fz_c * mu, 0.0 if clipped else fz_c * dmu / den


@nb.njit(cache=True)
def _corner_setup(st, kp, v, td_axle, fz_n, cap_nm, drive_nm, fx_n, kslip, a_diag, brake_nm, spin, roll_nm,
                  stuck):
    """Per corner: brake capacity, drive torque, rolling-resistance moment, tyre force and its linearisation,
    and whether a wheel at rest stays held by its brakes (stiction)."""
    dt = kp.dt
    for c in range(4):
        stuck[c] = False
        spin[c] = 0.0
        brake_nm[c] = 0.0
        cap_oem, cap_ehb = _brake_capacity(st, kp, c)
        cap_nm[c] = cap_oem + cap_ehb
        drive_nm[c] = 0.5 * td_axle if c // 2 == kp.drive_axle else 0.0
        r = kp.radius[c]
        # rolling resistance is a moment of the rolling wheel (none on a locked wheel)
        roll_nm[c] = kp.c_roll * fz_n[c] * r * math.tanh(st.omega[c] * r / 0.05)
        s, fx_c, k_c = _tyre(st, kp, c, v, fz_n[c])
        fx_n[c] = fx_c
        kslip[c] = k_c
        st.slip[c] = s
        a_diag[c] = kp.inertia[c] / dt + kslip[c] * r * r
        w0 = st.omega[c]
        if w0 > 1e-9:
            spin[c] = 1.0
        elif w0 < -1e-9:
            spin[c] = -1.0
        else:
            net = drive_nm[c] - r * fx_n[c] - roll_nm[c]
            if abs(net) <= cap_nm[c]:
                stuck[c] = True
            else:
                spin[c] = 1.0 if net > 0.0 else -1.0


@nb.njit(cache=True)
def _chassis_solve(st, kp, f_drag, f_grav, cap_nm, drive_nm, fx_n, kslip, a_diag, resid_nm, brake_nm, dw, spin,
                   roll_nm, stuck):
    """Linearly implicit Euler step of body speed and four wheel speeds, coupled through the linearised tyre
    forces; brakes give +-capacity on a turning wheel and hold a wheel that would reverse (stiction), iterated
    until the set of held wheels settles. Returns the speed change dv (m/s); dw holds the wheel speed changes."""
    m = kp.mass
    dt = kp.dt
    dv = 0.0
    for _it in range(4):
        den_v = m / dt
        rhs = fx_n[0] + fx_n[1] + fx_n[2] + fx_n[3] - f_drag - f_grav
        for c in range(4):
            r = kp.radius[c]
            if stuck[c]:
                dw[c] = -st.omega[c]
                den_v += kslip[c]
                rhs += kslip[c] * r * dw[c]
            else:
                brake_nm[c] = cap_nm[c] * spin[c]
                resid_nm[c] = drive_nm[c] - brake_nm[c] - r * fx_n[c] - roll_nm[c]
                den_v += kslip[c] * (kp.inertia[c] / dt) / a_diag[c]
                rhs += kslip[c] * r * resid_nm[c] / a_diag[c]
        dv = rhs / den_v
        changed = False
        for c in range(4):
            r = kp.radius[c]
            if stuck[c]:
                fnew = fx_n[c] + kslip[c] * (r * dw[c] - dv)
                treq = drive_nm[c] - r * fnew - roll_nm[c] - kp.inertia[c] * dw[c] / dt
                if abs(treq) > cap_nm[c] * (1.0 + 1e-12):
                    stuck[c] = False
                    net = drive_nm[c] - r * fnew - roll_nm[c]
                    spin[c] = 1.0 if net > 0.0 else -1.0
                    changed = True
                else:
                    brake_nm[c] = treq
            else:
                dw[c] = (resid_nm[c] + kslip[c] * r * dv) / a_diag[c]
                wn = st.omega[c] + dw[c]
                if spin[c] * wn < 0.0 and cap_nm[c] > 0.0:
                    stuck[c] = True
                    changed = True
        if not changed:
            break
    return dv


@nb.njit(cache=True)
def _chassis_commit(st, kp, v, dv, fz_n, cap_nm, drive_nm, fx_n, kslip, brake_nm, dw, roll_nm):
    """Apply the step: wheel states, tyre forces, each brake system's share of the brake torque, and the energy
    accounts at the step's mid speeds. Brake heat (thesis Eq 3.2) goes to the pie sector under the caliper
    (4.3.1.2). Returns (drive work this step (J), mean driven-wheel speed (rad/s), mid body speed (m/s))."""
    dt = kp.dt
    v_mid = v + 0.5 * dv
    e_drive = 0.0
    w_drv_mid = 0.0
    e_tyre = 0.0
    e_roll = 0.0
    for c in range(4):
        r = kp.radius[c]
        fnew = fx_n[c] + kslip[c] * (r * dw[c] - dv)
        w_mid = st.omega[c] + 0.5 * dw[c]
        pb = brake_nm[c] * w_mid * dt
        cap_oem, _ = _brake_capacity(st, kp, c)
        share = cap_oem / cap_nm[c] if cap_nm[c] > 0.0 else 0.0
        st.t_oem[c] = abs(brake_nm[c]) * share
        st.t_ehb[c] = abs(brake_nm[c]) * (1.0 - share)
        st.energy_j[E_BRAKE_OEM] += pb * share
        st.energy_j[E_BRAKE_EHB] += pb * (1.0 - share)
        k = int(st.angle[c] / (0.5 * math.pi)) % N_SECTORS
        st.qacc[c, 0, k] += pb * share
        st.qacc[c, 1, k] += pb * (1.0 - share)
        st.tacc[c, k] += dt
        e_drive += drive_nm[c] * w_mid * dt
        if c // 2 == kp.drive_axle:
            w_drv_mid += 0.5 * w_mid
        e_roll += roll_nm[c] * w_mid * dt
        e_tyre += fnew * (r * w_mid - v_mid) * dt
        st.fx[c] = fnew
        st.fz[c] = fz_n[c]
        st.td[c] = drive_nm[c]
        st.t_hub[c] = drive_nm[c] - brake_nm[c]  # drive shaft and disc act on the hub; tyre, rim outboard
        st.omega[c] += dw[c]
        st.angle[c] = (st.angle[c] + w_mid * dt) % (2.0 * math.pi)
    st.energy_j[E_DRIVE] += e_drive
    st.energy_j[E_TYRE] += e_tyre
    st.energy_j[E_ROLL] += e_roll
    return e_drive, w_drv_mid, v_mid


@nb.njit(cache=True)
def _electric_drive_power(st, kp, mp, bp, bs, me, soc_t, ocv_t, t_m, w_drv_mid, e_drive, aux):
    """Battery-electric drive: motor electrical power at the step's mean speed (thesis 4.6.1), inverter (4.6.3),
    battery (4.7), and their energy accounts."""
    dt = kp.dt
    w_m_mid = w_drv_mid * kp.m_ratio
    motor_electrical_env(mp, t_m, w_m_mid, bs.open_circuit_voltage_v, me)
    p_el = me.electrical_power_w
    p_inv = inverter_battery_power_env(kp.inv_eta, kp.inv_eta_r, kp.inv_vd, p_el, me.current_a)
    p_req = p_inv + aux
    battery_step_env(bp, bs, soc_t, ocv_t, p_req, dt, kp.ambient)
    e_shaft = t_m * w_m_mid * dt
    st.energy_j[E_SHAFT] += e_shaft
    if e_drive < 0.0:
        st.energy_j[E_WHEEL_REGEN] -= e_drive
    if bs.delivered_power_w < 0.0:
        st.energy_j[E_BATT_CHARGED] -= bs.delivered_power_w * dt
    st.energy_j[E_DRIVETRAIN] += e_shaft - e_drive
    st.energy_j[E_MOTOR_ELEC] += p_el * dt
    st.energy_j[E_COPPER] += me.copper_loss_w * dt
    st.energy_j[E_INVERTER] += (p_inv - p_el) * dt
    st.energy_j[E_AUX] += aux * dt
    st.energy_j[E_BATT_UNSERVED] += (p_req - bs.delivered_power_w) * dt
    st.energy_j[E_BATT_TERMINAL] = bs.terminal_energy_j
    st.energy_j[E_BATT_CHEM] = bs.chemical_energy_j
    st.energy_j[E_BATT_LOSS] = bs.resistive_loss_j
    st.t_motor = t_m
    st.w_motor = w_m_mid
    st.i2_acc += me.current_a * me.current_a * dt


@nb.njit(cache=True)
def _thermal_period(st, kp, i, net_i, mu_t, mu_v, is_motor, mp, ms, tscratch):
    """Slow parts, once per thermal period: the brake discs' and pads' heat networks (thesis 3.1.1, 4.3), the pad
    friction at the new temperatures (6.3.1, 6.3.2) and the motor winding heat of the period's RMS current
    (4.6.2)."""
    period = kp.thermal_steps * kp.dt
    thermal_update(st, kp, i, net_i, period, st.v, tscratch)
    pad_friction(st, kp, i, net_i, mu_t, mu_v, kp.mu_pad_w)
    if is_motor:
        motor_thermal_env(mp, ms, math.sqrt(st.i2_acc / period), kp.ambient, period)
        st.i2_acc = 0.0


@nb.njit(cache=True)
def _sensors(i, st, kp, sin_th, bs, ms, sens_buf, meas):
    """Sensors once per sensor period (thesis 5.5): true values into a ring buffer, read back with each channel's
    delay (the torque wheels' radio link, 6.2.2), plus seeded noise and quantisation, into meas[i]."""
    ux = 1 - kp.drive_axle  # undriven axle: its wheels give the vehicle speed
    ks = sens_buf.shape[2]
    cnt = st.sens_count
    kw = cnt % ks
    sens_buf[i, M_SPEED, kw] = 0.5 * (st.omega[2 * ux] * kp.radius[2 * ux]
                                      + st.omega[2 * ux + 1] * kp.radius[2 * ux + 1])
    sens_buf[i, M_ACCEL, kw] = st.a + kp.g * sin_th
    sens_buf[i, M_PEDAL, kw] = st.pedal
    sens_buf[i, M_THROTTLE, kw] = st.throttle
    sens_buf[i, M_POEM, kw] = st.p_oem[0]
    sens_buf[i, M_POEM + 1, kw] = st.p_oem[1]
    for c in range(4):
        sens_buf[i, M_EHB + c, kw] = st.p_ehb[c]
        sens_buf[i, M_OMEGA + c, kw] = st.omega[c]
        sens_buf[i, M_TW + c, kw] = st.t_hub[c]  # RoadDyn between hub and rim (6.2.2): not fx r
    sens_buf[i, M_TE, kw] = st.t_engine
    sens_buf[i, M_WE, kw] = st.w_engine
    sens_buf[i, M_TM, kw] = st.t_motor
    sens_buf[i, M_WM, kw] = st.w_motor
    sens_buf[i, M_VB, kw] = bs.terminal_voltage_v
    sens_buf[i, M_IB, kw] = bs.current_a
    sens_buf[i, M_SOC, kw] = bs.soc_percent
    sens_buf[i, M_TWIND, kw] = ms.winding_temperature_c
    abs_any = 0.0
    for c in range(4):
        if st.abs_mode[c] != ABS_OFF:
            abs_any = 1.0
    sens_buf[i, M_ABS, kw] = abs_any
    for ch in range(N_MEAS):
        is_tw = ch >= M_TW and ch < M_TW + 4
        delay = kp.tw_delay if is_tw else kp.sig_delay
        d0 = int(delay)
        fr = delay - d0
        if cnt >= d0 + 1:
            x0 = sens_buf[i, ch, (cnt - d0) % ks]
            x1 = sens_buf[i, ch, (cnt - d0 - 1) % ks]
            val = x0 * (1.0 - fr) + x1 * fr
        else:
            val = sens_buf[i, ch, 0]
        sd = 0.0
        q = 0.0
        if is_tw:
            sd = kp.tw_noise
        elif ch == M_POEM or ch == M_POEM + 1 or (ch >= M_EHB and ch < M_EHB + 4):
            sd = kp.p_noise
            q = kp.p_quant
        elif ch == M_ACCEL:
            sd = kp.a_noise
        elif ch >= M_OMEGA and ch < M_OMEGA + 4:
            sd = kp.w_noise
        elif ch == M_PEDAL:
            q = kp.pedal_quant
        if sd > 0.0:
            val += sd * hash_normal(kp.seed, cnt, ch)
        if q > 0.0:
            val = q * math.floor(val / q + 0.5)
        meas[i, ch] = val
    st.sens_count = cnt + 1


@nb.njit(cache=True)
def _log_row(i, st, grade, srow, sdt, scn, sc_speed, bs, ms, meas, net_i, lg):
    """One row of the LOG_SIGNALS log (vehicle.signals)."""
    lg[L_TIME] = st.t
    lg[L_SPEED] = st.v
    lg[L_ACCEL] = st.a
    lg[L_DIST] = st.x
    lg[L_ELEV] = st.z
    lg[L_GRADE] = grade
    lg[L_TARGET] = sample(sc_speed, srow, st.t, sdt, scn)
    lg[L_THROTTLE] = st.throttle
    lg[L_PEDAL] = st.pedal
    lg[L_POEM] = st.p_oem[0]
    lg[L_POEM + 1] = st.p_oem[1]
    for c in range(4):
        lg[L_EHB_REQ + c] = st.ehb_req_now[c]
        lg[L_EHB_P + c] = st.p_ehb[c]
        lg[L_PWHEEL + c] = st.p_wheel[c]
        lg[L_ABS + c] = 1.0 if st.abs_mode[c] != ABS_OFF else 0.0
        lg[L_OMEGA + c] = st.omega[c]
        lg[L_SLIP + c] = st.slip[c]
        lg[L_FX + c] = st.fx[c]
        lg[L_FZ + c] = st.fz[c]
        lg[L_TD + c] = st.td[c]
        lg[L_TOEM + c] = st.t_oem[c]
        lg[L_TEHB + c] = st.t_ehb[c]
        lg[L_MU_OEM + c] = st.mu_oem[c]
        lg[L_MU_EHB + c] = st.mu_ehb[c]
        lg[L_TDISC + c] = mean_disc_temperature(st, c, net_i, i)
        lg[L_TSURF + c] = contact_temperature(st, c, 0, net_i, i)
        lg[L_TPAD_OEM + c] = st.temp[c, OEM_PAD]
        lg[L_TPAD_EHB + c] = st.temp[c, EHB_PAD]
    lg[L_TE] = st.t_engine
    lg[L_WE] = st.w_engine
    lg[L_GEAR] = st.gear * (1.0 if st.clutch > 0.0 else 0.0)
    lg[L_TM] = st.t_motor
    lg[L_WM] = st.w_motor
    lg[L_TM_DRIVE_MAX] = st.m_tdmax
    lg[L_TM_REGEN_MAX] = st.m_trmax
    lg[L_REGEN_REQ] = st.regen_req_now
    lg[L_VB] = bs.terminal_voltage_v
    lg[L_IB] = bs.current_a
    lg[L_PB] = bs.delivered_power_w
    lg[L_SOC] = bs.soc_percent
    lg[L_TWIND] = ms.winding_temperature_c
    lg[L_AUX] = st.aux_now
    lg[L_TBAT] = bs.temperature_c
    for ch in range(N_MEAS):
        lg[L_MEAS + ch] = meas[i, ch]


@nb.njit(cache=True)
def mean_disc_temperature(st, c, net_i, i):
    n_disc, mass = net_i[0], net_i[2]
    num = 0.0
    den = 0.0
    for j in range(n_disc[c]):
        num += mass[i, c, j] * st.temp[c, j]
        den += mass[i, c, j]
    return num / den


# ---------------------------------------------------------------------------------------------- main loop
@nb.njit(cache=True)
def _advance_env(i, st, kp, n_steps, ext_req, sc_row, sc_speed, sc_grade, sc_pedal, sc_throttle, sc_ehb, sc_dt,
                 sc_len, sc_mode, sc_neutral, ehb_buf, drv_buf, sens_buf, meas, log, log_stride, log_count,
                 net_i, tables, ev, chn, c_net, work, stuck):
    """Advance env i by n_steps physics steps, stage by stage. work (WORK_SHAPE) and stuck (4,) bool: scratch
    space from the caller (allocating it here, once per env and call, cost more than a physics step at one step
    per call)."""
    (pedal_x, pedal_y, mu_t, mu_v, torque_rpm, torque_nm) = tables
    # the emulation chain, when a host runs one (zero-length arrays otherwise), every c_steps physics steps
    has_chain = chn[0].shape[0] > 0
    c_steps = chn[14]
    c_omega = work[11, :4]
    c_poem = work[12, :2]
    tscratch = work[13:16]
    # battery-electric drive: per-env driveline records (vehicle.driveline dtypes) and inputs
    (mot_p, bat_p, mot_th, bat_s, mot_lim, mot_el, soc_t, ocv_t, regen_req, sc_aux) = ev
    mp = mot_p[i]
    bp = bat_p[i]
    ms = mot_th[i]
    bs = bat_s[i]
    ml = mot_lim[i]
    me = mot_el[i]
    is_motor = kp.prop_kind == PROP_MOTOR
    dt = kp.dt
    if is_motor:
        battery_limits_env(bp, bs, soc_t, ocv_t, dt)
    srow = sc_row[i]
    scn = sc_len[srow]
    sdt = sc_dt[srow]
    mode = sc_mode[srow]
    neutral = sc_neutral[srow]
    n_log = log.shape[1]
    # per-corner scratch rows
    (fz_n, cap_nm, drive_nm, fx_n, kslip, a_diag, resid_nm, brake_nm, dw, spin, roll_nm) = (
        work[0, :4], work[1, :4], work[2, :4], work[3, :4], work[4, :4], work[5, :4], work[6, :4], work[7, :4],
        work[8, :4], work[9, :4], work[10, :4])
    for _ in range(n_steps):
        t = st.t
        stp = st.step
        if has_chain and stp % c_steps == 0:
            _chain_period(i, kp, chn, c_net, meas, ext_req, regen_req, c_omega, c_poem, tscratch)
        grade = sample(sc_grade, srow, t, sdt, scn)
        cos_th = 1.0 / math.sqrt(1.0 + grade * grade)
        sin_th = grade * cos_th
        v = st.v
        if stp % kp.drv_period_steps == 0:
            _driver_commands(i, st, kp, t, v, cos_th, sin_th, mode, is_motor, srow, sdt, scn, sc_speed, sc_pedal,
                             sc_throttle, pedal_x, pedal_y, torque_rpm, torque_nm)
            _driver_pedals(i, st, kp, stp, mode, drv_buf)
            _gearbox(st, kp, is_motor, neutral)
        td_axle, t_m, w_m, aux = _propulsion(i, st, kp, t, is_motor, neutral, srow, sdt, scn, sc_aux, regen_req, mp,
                                             ms, bs, ml, torque_rpm, torque_nm)
        _oem_hydraulics(st, kp, stp, pedal_x, pedal_y)
        _ehb_actuator(i, st, kp, stp, t, ext_req, sc_ehb, srow, sdt, scn, ehb_buf)
        _wheel_loads(st, kp, cos_th, sin_th, fz_n)
        f_drag = kp.half_rho_cda * v * abs(v)
        f_grav = kp.mass * kp.g * sin_th
        _corner_setup(st, kp, v, td_axle, fz_n, cap_nm, drive_nm, fx_n, kslip, a_diag, brake_nm, spin, roll_nm,
                      stuck)
        dv = _chassis_solve(st, kp, f_drag, f_grav, cap_nm, drive_nm, fx_n, kslip, a_diag, resid_nm, brake_nm, dw,
                            spin, roll_nm, stuck)
        e_drive, w_drv_mid, v_mid = _chassis_commit(st, kp, v, dv, fz_n, cap_nm, drive_nm, fx_n, kslip, brake_nm,
                                                    dw, roll_nm)
        st.energy_j[E_DRAG] += f_drag * v_mid * dt
        if is_motor:
            _electric_drive_power(st, kp, mp, bp, bs, me, soc_t, ocv_t, t_m, w_drv_mid, e_drive, aux)
        st.z += sin_th * v_mid * dt
        st.x += cos_th * v_mid * dt
        st.v = v + dv
        st.a = dv / dt
        st.t = t + dt
        st.step = stp + 1
        if st.step % kp.thermal_steps == 0:
            _thermal_period(st, kp, i, net_i, mu_t, mu_v, is_motor, mp, ms, tscratch)
        if st.step % kp.sens_period_steps == 0:
            _sensors(i, st, kp, sin_th, bs, ms, sens_buf, meas)
        if log_stride > 0 and st.step % log_stride == 0:
            row = log_count[i]
            if row < n_log:
                _log_row(i, st, grade, srow, sdt, scn, sc_speed, bs, ms, meas, net_i, log[i, row])
                log_count[i] = row + 1


# Compiled without numba's reference counting (_nrt=False): with it, every one of the ~100 arrays the step body
# unpacks is incref'd and decref'd (atomics) per env and call, which took half the time of a step. Such
# functions must not allocate; callers pass scratch space (work, stuck) and keep the arrays alive.
@nb.njit(cache=True, _nrt=False)
def advance_range(lo, hi, state, kp, n_steps, ext_req, sc_row, sc_speed, sc_grade, sc_pedal, sc_throttle, sc_ehb,
                  sc_dt, sc_len, sc_mode, sc_neutral, ehb_buf, drv_buf, sens_buf, meas, log, log_stride, log_count,
                  net, tables, ev, chn, c_net, work, stuck):
    """Advance envs lo..hi-1 by n_steps physics steps (the per-env body inlined: one call for the range)."""
    for i in range(lo, hi):
        _advance_env(i, state[i], kp[i], n_steps, ext_req, sc_row, sc_speed, sc_grade, sc_pedal, sc_throttle,
                     sc_ehb, sc_dt, sc_len, sc_mode, sc_neutral, ehb_buf, drv_buf, sens_buf, meas, log, log_stride,
                     log_count, net, tables, ev, chn, c_net, work, stuck)


@nb.njit(cache=True, parallel=True)
def advance(state, kp, n_steps, ext_req, sc_row, sc_speed, sc_grade, sc_pedal, sc_throttle, sc_ehb, sc_dt, sc_len,
            sc_mode, sc_neutral, ehb_buf, drv_buf, sens_buf, meas, log, log_stride, log_count, net, tables, ev, chn,
            c_net):
    """Advance every env by n_steps physics steps, ranges of envs spread over the numba threads."""
    n = state.shape[0]
    n_ranges = min(n, 64)  # a constant: nb.get_num_threads() here would make the function uncacheable
    work = np.zeros((n_ranges, WORK_SHAPE[0], WORK_SHAPE[1]))
    stuck = np.zeros((n_ranges, 4), dtype=np.bool_)
    for r in nb.prange(n_ranges):
        advance_range(r * n // n_ranges, (r + 1) * n // n_ranges, state, kp, n_steps, ext_req, sc_row, sc_speed,
                      sc_grade, sc_pedal, sc_throttle, sc_ehb, sc_dt, sc_len, sc_mode, sc_neutral, ehb_buf, drv_buf,
                      sens_buf, meas, log, log_stride, log_count, net, tables, ev, chn, c_net, work[r], stuck[r])


@nb.njit(cache=True)
def advance_serial(state, kp, n_steps, ext_req, sc_row, sc_speed, sc_grade, sc_pedal, sc_throttle, sc_ehb, sc_dt,
                   sc_len, sc_mode, sc_neutral, ehb_buf, drv_buf, sens_buf, meas, log, log_stride, log_count, net,
                   tables, ev, chn, c_net):
    """The same on one thread: small batches do not wait on a thread pool. (lo is typed int64 as in advance: a
    literal 0 would compile the whole step body a second time.)"""
    advance_range(np.int64(0), state.shape[0], state, kp, n_steps, ext_req, sc_row, sc_speed, sc_grade, sc_pedal,
                  sc_throttle, sc_ehb, sc_dt, sc_len, sc_mode, sc_neutral, ehb_buf, drv_buf, sens_buf, meas, log,
                  log_stride, log_count, net, tables, ev, chn, c_net, np.zeros(WORK_SHAPE), np.zeros(4, dtype=np.bool_))


@nb.njit(cache=True)
def init_thermal(state, kp, net, temp0, idx):
    """Set every node of envs idx to temp0[i] (degC) and the enthalpies to match."""
    material, mass = net[1], net[2]
    mat_t, mat_c, mat_h = net[18], net[19], net[20]
    for i in idx:
        st = state[i]
        for c in range(4):
            for j in range(N_NODES):
                mtl = material[c, j]
                st.temp[c, j] = temp0[i]
                if mtl >= 0:
                    st.h[c, j] = mass[i, c, j] * enthalpy_from_temperature(temp0[i], mat_t[mtl], mat_c[mtl],
                                                                          mat_h[mtl])
                else:
                    st.h[c, j] = 0.0


@nb.njit(cache=True)
def stored_heat(state, net, idx):
    """Enthalpy (J) held by the brake networks of envs idx, relative to 0 degC."""
    material = net[1]
    out = np.zeros(idx.shape[0])
    for k in range(idx.shape[0]):
        i = idx[k]
        for c in range(4):
            for j in range(N_NODES):
                if material[c, j] >= 0:
                    out[k] += state[i].h[c, j]
    return out
