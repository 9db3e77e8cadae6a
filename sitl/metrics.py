"""Section V metrics from the time series of a run (numpy; vectorised)."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from tricopter_common import so3
from tricopter_common.layout import N_VA, REF, STATE, va_q, va_w

PAIRS = ((0, 1), (0, 2), (1, 2))
SPINS = [va_w(i).start + 2 for i in range(N_VA)]  # where y has each propeller's spin, m_omega_i . e3


def settle_time(t: NDArray[np.float64], err: NDArray[np.float64], threshold: float) -> float:
    """Earliest time after which err < threshold for the rest of the run (NaN if it never does)."""
    above = np.nonzero(~(err < threshold))[0]
    if above.size == 0:
        return float(t[0])
    k = above[-1] + 1
    return float(t[k]) if k < t.size else math.nan


def series(t: NDArray[np.float64],  # noqa: ARG001  (unused, kept: its callers, sitl/scenario.py's too, pass it)
           y: NDArray[np.float64], refs: NDArray[np.float64], b_F: float) -> dict[str, NDArray[np.float64]]:
    """Derived series: position error, Psi (A1), pairwise VA differences, thrusts, spins."""
    R = so3.quat_to_rot(y[:, STATE.Q])
    R_d = so3.quat_to_rot(refs[:, REF.Q])
    q_b = np.stack([so3.quat_to_rot(y[:, va_q(i)])[:, :, 2] for i in range(N_VA)], axis=1)
    spin = y[:, SPINS]
    out = {
        "pos_err_m": np.linalg.norm(y[:, STATE.X] - refs[:, REF.X], axis=1),
        "psi": so3.psi(R_d, R),
        "thrust_n": b_F * spin ** 2,
        "spin_rad_s": spin,
    }
    for i, j in PAIRS:
        out[f"va_pair_psi_{i + 1}{j + 1}"] = 1.0 - np.einsum("nk,nk->n", q_b[:, i], q_b[:, j])
    return out


def _f(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def paper_metrics(t: NDArray[np.float64], s: dict[str, NDArray[np.float64]]) -> dict[str, object]:
    """The metrics of issue 2 over a run ending at t[-1]."""
    t_end = float(t[-1])
    last = t >= t_end - 50.0
    after5 = t >= 5.0
    pair = np.max(np.stack([s[f"va_pair_psi_{i + 1}{j + 1}"] for i, j in PAIRS]), axis=0)
    m: dict[str, object] = {
        "pos_err_max_last50_m": _f(np.max(s["pos_err_m"][last])),
        "att_psi_max_last50": _f(np.max(s["psi"][last])),
        "va_pair_psi_max_last50": _f(np.max(pair[last])),
        "t_pos_settle_s": _f(settle_time(t, s["pos_err_m"], 0.02)),
        "t_att_settle_s": _f(settle_time(t, s["psi"], 1e-3)),
        "pos_err_initial_m": _f(s["pos_err_m"][0]),
        "att_psi_initial": _f(s["psi"][0]),
    }
    if np.any(after5):
        m["thrust_range_after5s_n"] = [_f(np.min(s["thrust_n"][after5])), _f(np.max(s["thrust_n"][after5]))]
        m["spin_range_after5s_rad_s"] = [_f(np.min(s["spin_rad_s"][after5])), _f(np.max(s["spin_rad_s"][after5]))]
    else:
        m["thrust_range_after5s_n"] = None
        m["spin_range_after5s_rad_s"] = None
    m["thrust_peak_n"] = _f(np.max(s["thrust_n"]))
    m["spin_peak_abs_rad_s"] = _f(np.max(np.abs(s["spin_rad_s"])))
    return m
