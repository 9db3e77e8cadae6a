"""The plot channel of the live view and the recordings: one vehicle's values at one time, as JSON
(``/vehicle_N/plot``). Pure: no SDK."""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from sitl.view.kinematics import _continuous_rotvec, _kinematics, _ref_pose
from tricopter_common.layout import STATE

if TYPE_CHECKING:
    from sitl.view.scene import VehicleGeometry


def plot_topic(vehicle: int) -> str:
    """The JSON plot channel of one vehicle (:func:`plot_values`)."""
    return f"/vehicle_{vehicle}/plot"


# a JSON Schema for the plot channel (the SDK needs "type": "object"; the properties are documentation)
PLOT_SCHEMA: dict[str, Any] = {
    "type": "object", "title": "tricopter.Plot",
    "properties": {
        "t_s": {"type": "number", "description": "simulated time [s]"},
        "vehicle": {"type": "integer"},
        "psi": {"type": ["number", "null"], "description": "attitude error Psi(Q, Q_d), eq. (A1), in [0, 2]"},
        "rotvec_rad": {"type": "array", "description": "continuous rotation vector of Q (base -> world)"},
    },
}


# --- the plot channel ---------------------------------------------------------------------------------------


def _num(x: float) -> float | None:
    """A JSON number: non-finite -> null (JSON has no NaN, and a viewer's JSON parser refuses it)."""
    x = float(x)
    return x if math.isfinite(x) else None


def _nums(a: Iterable[float]) -> list[float | None]:
    return [v if math.isfinite(v) else None for v in map(float, a)]


def plot_values(vehicle: int, t_s: float, y: ArrayLike, geom: VehicleGeometry, *, r: ArrayLike | None = None,
                thrust_n: ArrayLike | None = None, va_axis_ref_b: ArrayLike | None = None,
                rotvec_prev_rad: ArrayLike | None = None, margin: float = math.nan, battery_v: float = math.nan,
                battery_remaining: float = math.nan, mode: int | str | None = None) -> dict[str, Any]:
    """The plot channel's values of one vehicle at one time, a JSON-able dict (non-finite -> null).

    - ``x_m``, ``v_m_s`` (world); ``q_wxyz`` (Q as in y) and ``rotvec_rad``, the continuous rotation
      vector (:func:`continuous_rotvec` from ``rotvec_prev_rad``, the previous sample's);
    - with a reference r: ``x_d_m``, ``q_d_wxyz``, ``e_x_m`` = x - x_d and its norm, ``psi`` = Psi(Q, Q_d)
      = 2 - sqrt(1 + tr(Q_d^T Q)) (A1), ``e_q`` = S^-1(E - E^T) / (2 sqrt(1 + tr E)), E = Q_d^T Q (6),
      ``att_err_deg`` (Psi = 2 - 2 cos(theta / 2): theta = 2 acos(1 - Psi / 2));
    - per VA: ``va_axis_b`` q_i = Q_i e3 (I_b); with the references q_i,d (``va_axis_ref_b``, (3, 3) rows
      in I_b): ``va_psi`` Psi_i = 1 - q_i . q_i,d (13) and ``va_err_deg``; ``rotor_speed_rad_s``
      (m_omega_i . e3), ``thrust_n`` (given, else the plant's b_F w^2), ``gimbal_theta1_rad``,
      ``gimbal_theta2_rad`` (the encoders);
    - ``margin`` (autopilot/feasibility.py), ``battery_v``, ``battery_remaining``, ``mode``.
    """
    yl = np.asarray(y, dtype=float).tolist()
    k = _kinematics(yl)
    f = [geom.b_F * w * w for w in k.w3] if thrust_n is None else np.asarray(thrust_n, dtype=float).tolist()
    out: dict[str, Any] = {
        "t_s": float(t_s), "vehicle": int(vehicle),
        "x_m": _nums(k.x_w), "v_m_s": _nums(yl[STATE.V]), "w_b_rad_s": _nums(yl[STATE.W]),
        "q_wxyz": _nums(yl[STATE.Q]),
        "rotvec_rad": _nums(_continuous_rotvec(k.q_wb, None if rotvec_prev_rad is None else
                                               [float(c) for c in rotvec_prev_rad])),  # type: ignore[union-attr]
        "x_d_m": None, "q_d_wxyz": None, "e_x_m": None, "e_x_norm_m": None, "psi": None, "e_q": None,
        "att_err_deg": None,
        "va_axis_b": [_nums(va.axis_b) for va in k.vas], "va_psi": None, "va_err_deg": None,
        "rotor_speed_rad_s": _nums(k.w3), "thrust_n": _nums(f),
        "gimbal_theta1_rad": [va.theta_1 for va in k.vas], "gimbal_theta2_rad": [va.theta_2 for va in k.vas],
        "margin": _num(margin), "battery_v": _num(battery_v), "battery_remaining": _num(battery_remaining),
        "mode": mode if mode is None or isinstance(mode, str) else _mode_name(int(mode)),
    }
    ref = _ref_pose(r)
    if ref is not None:
        x_d, (dw, dx, dy, dz) = ref
        qw, qx, qy, qz = k.q_wb
        # p = q_d^* (x) q is E = Q_d^T Q: 1 + tr E = 4 p_w^2, S^-1(E - E^T) = 4 p_w p_v
        pw = dw * qw + dx * qx + dy * qy + dz * qz
        pv = (dw * qx - dx * qw - dy * qz + dz * qy, dw * qy + dx * qz - dy * qw - dz * qx,
              dw * qz - dx * qy + dy * qx - dz * qw)
        apw = min(1.0, abs(pw))
        psi = 2.0 - 2.0 * apw  # (A1): 2 - sqrt(1 + tr(Q_d^T Q))
        sgn = 0.0 if pw == 0.0 else math.copysign(1.0, pw)  # (6): e_Q = S^-1(E - E^T) / (2 sqrt(1 + tr E))
        e_x = tuple(a - b for a, b in zip(k.x_w, x_d, strict=True))
        out.update(x_d_m=_nums(x_d), q_d_wxyz=_nums(ref[1]), e_x_m=_nums(e_x), e_x_norm_m=_num(math.hypot(*e_x)),
                   psi=_num(psi), e_q=_nums([sgn * c for c in pv]),
                   att_err_deg=_num(math.degrees(2.0 * math.acos(apw))))
    if va_axis_ref_b is not None:
        qd = np.asarray(va_axis_ref_b, dtype=float).tolist()
        dots = [max(-1.0, min(1.0, sum(a * b for a, b in zip(va.axis_b, qd[i], strict=True))))
                for i, va in enumerate(k.vas)]
        out.update(va_psi=_nums([1.0 - d for d in dots]), va_err_deg=_nums([math.degrees(math.acos(d)) for d in dots]))
    return out


def _mode_name(mode: int) -> str:
    from tricopter_common.messages import FlightMode

    try:
        return FlightMode(mode).name
    except ValueError:
        return str(mode)


def json_safe(values: Mapping[str, Any]) -> bool:
    """Is this dict strict JSON (no NaN, no inf)? For the tests and the wiring's checks."""
    import json

    try:
        json.dumps(values, allow_nan=False)
    except ValueError:
        return False
    return True
