"""Dashboard rendering: the last seconds of one env (speed, pedal, deceleration, regen and friction torque,
SOC, temperatures) as an RGB image, drawn with matplotlib's Agg canvas (no display needed)."""

from __future__ import annotations

import numpy as np

from vehicle import kernels as K
from vehicle.signals import CORNERS

from .reward import corner_brake_force_n, reference_decel

_FIELDS = ("time_s", "speed_mps", "pedal_travel_m", "decel_mps2", "reference_decel_mps2", "regen_torque_nm",
           "friction_torque_nm", "soc_percent", "disc_temperature_c", "winding_temperature_c")


class History:
    """Ring buffer of env 0's (or a chosen env's) dashboard signals at every control period."""

    def __init__(self, core, seconds: float = 20.0) -> None:
        self.core = core
        self.size = max(int(round(seconds / core.control_period_s)), 2)
        self.data = np.zeros((len(_FIELDS), self.size))
        self.count = 0
        names = core.observation_names
        self._i = {n: names.index(n) for n in names}
        self._regen = [names.index(f"motor{m}_regen_torque_nm") for m in range(core.n_motors)]
        self._disc = [names.index(f"chain_disc_temperature_{c}_c") for c in CORNERS]

    def reset(self) -> None:
        self.count = 0

    def record_all(self) -> None:
        self.record(0)

    def record(self, env: int) -> None:
        c = self.core
        st = c.plant.state[env]
        o = c.obs.out[env]
        p = c.plant
        row_s = p.sc_row[env]
        grade = K.sample(p.sc_grade, row_s, st["t"], p.sc_dt[row_s], p.sc_len[row_s])
        prop = float(np.sum(corner_brake_force_n(0.0, 0.0, st["td"], p.kp[env]["radius"])))
        ref = reference_decel(st["pedal"], st["throttle"], st["v"], grade, prop, c.weights.reference_gain,
                              p.kp[env], p._tables[0], p._tables[1])
        friction = float(st["t_oem"].sum())
        regen = float(sum(o[k] for k in self._regen))
        row = (st["t"], st["v"], st["pedal"], -st["a"], ref, regen, friction, o[self._i["soc_percent"]],
               max(o[k] for k in self._disc), o[self._i["motor0_winding_temperature_c"]])
        self.data[:, self.count % self.size] = row
        self.count += 1

    def arrays(self) -> dict[str, np.ndarray]:
        n = min(self.count, self.size)
        order = (np.arange(self.count - n, self.count)) % self.size
        return {f: self.data[k, order] for k, f in enumerate(_FIELDS)}


def dashboard(history: History | None, env: int = 0, width_px: int = 960, height_px: int = 640) -> np.ndarray:
    """(height, width, 3) uint8 image of the recorded seconds."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    dpi = 80
    fig = Figure(figsize=(width_px / dpi, height_px / dpi), dpi=dpi, layout="constrained")
    canvas = FigureCanvasAgg(fig)
    ax = fig.subplots(3, 2, sharex=True)
    d = history.arrays() if history is not None and history.count else {f: np.zeros(1) for f in _FIELDS}
    t = d["time_s"]
    ax[0, 0].plot(t, d["speed_mps"] * 3.6, "C0")
    ax[0, 0].set_ylabel("speed (km/h)")
    ax[0, 1].plot(t, d["pedal_travel_m"] * 1000, "C3")
    ax[0, 1].set_ylabel("brake pedal (mm)")
    ax[1, 0].plot(t, d["decel_mps2"], "C0", label="deceleration")
    ax[1, 0].plot(t, d["reference_decel_mps2"], "k--", lw=1, label="reference map")
    ax[1, 0].set_ylabel("decel (m/s²)")
    ax[1, 0].legend(loc="upper left", fontsize=8)
    ax[1, 1].plot(t, d["regen_torque_nm"], "C2", label="regen")
    ax[1, 1].plot(t, d["friction_torque_nm"], "C1", label="OEM friction")
    ax[1, 1].set_ylabel("wheel torque (Nm)")
    ax[1, 1].legend(loc="upper left", fontsize=8)
    ax[2, 0].plot(t, d["soc_percent"], "C4")
    ax[2, 0].set_ylabel("SOC (%)")
    ax[2, 1].plot(t, d["disc_temperature_c"], "C3", label="hottest disc (chain)")
    ax[2, 1].plot(t, d["winding_temperature_c"], "C5", label="motor winding")
    ax[2, 1].set_ylabel("temperature (°C)")
    ax[2, 1].legend(loc="upper left", fontsize=8)
    for a in ax[2]:
        a.set_xlabel("time (s)")
    canvas.draw()
    img = np.asarray(canvas.buffer_rgba())[:, :, :3].copy()
    return img


def show(img: np.ndarray, viewer=None):
    """Show an image in a matplotlib window (render_mode "human"); returns the viewer to reuse."""
    import matplotlib.pyplot as plt

    if viewer is None:
        fig, ax = plt.subplots(figsize=(img.shape[1] / 80, img.shape[0] / 80), dpi=80)
        ax.axis("off")
        viewer = (fig, ax.imshow(img))
        plt.show(block=False)
    else:
        viewer[1].set_data(img)
    viewer[0].canvas.draw_idle()
    plt.pause(0.001)
    return viewer


def close_viewer(viewer) -> None:
    import matplotlib.pyplot as plt

    plt.close(viewer[0])
