"""The paper's Fig. 2 panels from a run (matplotlib, Agg backend)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from sitl.metrics import PAIRS
from tricopter_common.layout import REF, STATE


def _thin(t: np.ndarray, dense_until_s: float = 5.0, every: int = 10) -> np.ndarray:
    """Indices: every sample during the transient, every `every`-th after it."""
    k = np.arange(t.size)
    return k[(t <= dense_until_s) | (k % every == 0)]


def plot_fig2(res, path: Path) -> None:
    t = res.t
    s = res.series
    ix = _thin(t)
    tt = t[ix]
    last = ix[t[ix] >= t[-1] - 50.0]
    fig = plt.figure(figsize=(16, 14), constrained_layout=True)
    gs = fig.add_gridspec(4, 3)

    def panel(r, c, title, ylabel, log=False):
        ax = fig.add_subplot(gs[r, c])
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("t [s]")
        ax.set_ylabel(ylabel)
        if log:
            ax.set_yscale("log")
        ax.grid(True, alpha=0.3)
        ax.set_xlim(t[0], t[-1])
        return ax

    ax = panel(0, 0, "(a) position error ||e_x||", "m", log=True)
    ax.plot(tt, s["pos_err_m"][ix], "k", lw=0.8)
    ax.axhline(0.02, color="r", ls="--", lw=0.7, label="0.02 m")
    ax.set_xscale("symlog", linthresh=2.0)
    ax.legend(fontsize=8)
    ax = panel(0, 1, "(a) ||e_x||, last 50 s", "m")
    ax.plot(t[last], s["pos_err_m"][last], "k", lw=0.8)
    ax.set_xlim(t[last[0]], t[-1])
    ax = panel(0, 2, "(b) attitude error Psi (A1)", "-", log=True)
    ax.plot(tt, np.maximum(s["psi"][ix], 1e-12), "k", lw=0.8)
    ax.axhline(1e-4, color="r", ls="--", lw=0.7, label="1e-4")
    ax.set_xscale("symlog", linthresh=2.0)
    ax.legend(fontsize=8)
    ax = panel(1, 0, "(b) Psi, last 50 s", "-")
    ax.plot(t[last], s["psi"][last], "k", lw=0.8)
    ax.set_xlim(t[last[0]], t[-1])

    ax = fig.add_subplot(gs[1, 1], projection="3d")
    ax.set_title("(c) track: desired (blue), actual (black)", fontsize=10)
    x_d, x = res.refs[ix, REF.X], res.y[ix, STATE.X]
    ax.plot(x_d[:, 0], x_d[:, 1], x_d[:, 2], "b", lw=1.0)
    ax.plot(x[:, 0], x[:, 1], x[:, 2], "k", lw=0.6)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")

    ax = panel(1, 2, "(d) VA pair differences 1 - q_i . q_j", "-")
    for i, j in PAIRS:
        ax.plot(tt, s[f"va_pair_psi_{i + 1}{j + 1}"][ix], lw=0.7, label=f"{i + 1} vs {j + 1}")
    ax.set_xscale("symlog", linthresh=2.0)
    ax.set_yscale("symlog", linthresh=1e-3)
    ax.legend(fontsize=8)

    ax = panel(2, 0, "(e) propeller thrusts f_i", "N")
    for i in range(3):
        ax.plot(tt, s["thrust_n"][ix, i], lw=0.7, label=f"f_{i + 1}")
    ax.set_xscale("symlog", linthresh=2.0)
    ax.set_yscale("symlog", linthresh=10.0)
    ax.legend(fontsize=8)
    ax = panel(2, 1, "(f) propeller speeds m_omega_i3", "rad/s")
    for i in range(3):
        ax.plot(tt, s["spin_rad_s"][ix, i], lw=0.7, label=f"VA {i + 1}")
    ax.set_xscale("symlog", linthresh=2.0)
    ax.legend(fontsize=8)
    ax = panel(2, 2, "(e) thrusts after 5 s", "N")
    late = ix[t[ix] >= 5.0]
    for i in range(3):
        ax.plot(t[late], s["thrust_n"][late, i], lw=0.7, label=f"f_{i + 1}")
    if late.size:
        ax.set_xlim(t[late[0]], t[-1])
    ax.legend(fontsize=8)

    # The gimbal components rotate with the propeller (the VA frame spins), so their magnitude is
    # what shows smoothness; the spin-axis torque is plotted as is.
    for c, (va, lab) in enumerate(((0, "(g) control torque u_1"), (2, "(h) control torque u_3"),
                                   (1, "(i) control torque u_2"))):
        ax = panel(3, c, lab, "N m")
        ax.plot(tt, np.hypot(res.u[ix, 3 * va], res.u[ix, 3 * va + 1]), lw=0.7, label="|u_xy| (gimbal)")
        ax.plot(tt, res.u[ix, 3 * va + 2], lw=0.7, label="u_z (spin)")
        ax.set_xscale("symlog", linthresh=2.0)
        ax.set_yscale("symlog", linthresh=1e-3)
        ax.legend(fontsize=8)
    m = res.metrics
    fig.suptitle(f"paper-fig2: wind={m.get('wind')}, control {m.get('control_rate_hz'):g} Hz, "
                 f"plant step {m.get('plant_step_s'):g} s  |  last 50 s: ||e_x|| <= "
                 f"{m.get('pos_err_max_last50_m'):.3g} m, Psi <= {m.get('att_psi_max_last50'):.3g}",
                 fontsize=12)
    fig.savefig(path, dpi=90)
    plt.close(fig)
