"""Vehicle, actuator, contact, sensor and wind parameters: typed, validated presets.

This is the one place where the vehicle's numbers live. The plant takes them as truth; the
autopilot holds its own :class:`VehicleParams` (usually the truth with the paper's parameter
errors applied, see :meth:`VehicleParams.with_errors`).

Every dataclass validates itself on construction and raises :class:`ParameterError` naming the
offending field, so a bad preset or file fails at load time, never mid-flight.

The checks themselves (``check_number``, ``check_range``, ``check_positive``, ``check_int``, ...)
are the project's only parameter checks: the dataclasses here and the autopilot's run-time
parameters (``autopilot.params``) both use them, so a value is refused for the same reasons and
with the same text wherever it is set.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import tomllib
from collections.abc import Collection
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray


class ParameterError(ValueError):
    """A parameter is unknown, missing, of the wrong type or shape, non-finite or out of range.

    The one error of every parameter check: the plant and autopilot configuration dataclasses
    here, and the autopilot's run-time parameters (``autopilot.params.ParamStore``). Its text
    names the parameter, the refused value and what was expected (the range), so a bad preset,
    file or PARAM_SET can be fixed from the message alone.
    """


# --- the checks --------------------------------------------------------------------------------
# Every parameter check of the project is one of these, so all of them refuse the same things
# (bools as numbers, NaN, inf, values out of range) with the same texts:
#   "<name>: <value> outside <range>"  and  "<name>: <value> is not <what>, range <range>".


def fmt_value(x: float) -> str:
    """x as short as it reads back exactly: %g (1e+09, 0.5) unless that rounds it (1000.0000001),
    so a message never shows a refused value equal to its bound."""
    s = f"{x:g}"
    return s if float(s) == x or not math.isfinite(x) else repr(float(x))


def fmt_range(lo: float | None = None, hi: float | None = None, *, lo_open: bool = False,
              hi_open: bool = False, unit: str = "") -> str:
    """The interval in the usual notation, "[0.1, 1000] 1/s^2", "(0, inf)"; "" if unbounded."""
    if lo is None and hi is None:
        return ""
    a = "(-inf" if lo is None else ("(" if lo_open else "[") + fmt_value(lo)
    b = "inf)" if hi is None else fmt_value(hi) + (")" if hi_open else "]")
    return f"{a}, {b}" + (f" {unit}" if unit and unit != "-" else "")


def _short(value: Any) -> str:
    r = repr(value)
    return r if len(r) <= 60 else r[:57] + "..."


def _refuse(name: str, shown: str, what: str, rng: str) -> ParameterError:
    return ParameterError(f"{name}: {shown} {what}" + (f", range {rng}" if rng else ""))


def check_number(name: str, value: Any, *, lo: float | None = None, hi: float | None = None,
                 lo_open: bool = False, hi_open: bool = False, integer: bool = False, unit: str = "") -> float:
    """value as a float if it is a finite number in the range (and a whole one if ``integer``).

    ``lo``/``hi`` None: unbounded on that side; ``lo_open``/``hi_open``: the bound itself is
    refused. Only numbers are numbers here: a bool, a string or an array is refused, so that a
    typo in a file (``m_b = "1.0"``, ``true``) is an error, not a silent conversion; text from a
    command line goes through :func:`parse_number` first. ``integer`` accepts integral floats
    (1.0), since MAVLink carries every parameter as a float.
    """
    rng = fmt_range(lo, hi, lo_open=lo_open, hi_open=hi_open, unit=unit)
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise _refuse(name, _short(value), "is not a number", rng)
    try:
        v = float(value)
    except OverflowError:  # an int beyond the float range (a JSON or TOML 1000-digit literal)
        raise ParameterError(f"{name}: {_short(value)} outside {rng or '(-inf, inf)'}") from None
    if not math.isfinite(v):
        raise _refuse(name, fmt_value(v), "is not finite", rng)
    if (lo is not None and (v <= lo if lo_open else v < lo)) or (hi is not None and (v >= hi if hi_open else v > hi)):
        raise ParameterError(f"{name}: {fmt_value(v)} outside {rng}")
    if integer and v != math.floor(v):
        raise _refuse(name, fmt_value(v), "is not an integer", rng)
    return v


def check_finite(name: str, value: Any, unit: str = "") -> float:
    """Any finite number."""
    return check_number(name, value, unit=unit)


def check_range(name: str, value: Any, lo: float, hi: float, unit: str = "", integer: bool = False) -> float:
    """A finite number in the closed interval [lo, hi]."""
    return check_number(name, value, lo=lo, hi=hi, unit=unit, integer=integer)


def check_positive(name: str, value: Any, unit: str = "") -> float:
    """A finite number > 0."""
    return check_number(name, value, lo=0.0, lo_open=True, unit=unit)


def check_nonnegative(name: str, value: Any, unit: str = "") -> float:
    """A finite number >= 0."""
    return check_number(name, value, lo=0.0, unit=unit)


def check_int(name: str, value: Any, *, lo: int | None = None, hi: int | None = None) -> int:
    """An int (not a bool, not 1.0: seeds and counts are written as ints) in [lo, hi]."""
    rng = fmt_range(lo, hi)
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise _refuse(name, _short(value), "is not an int", rng)
    if (lo is not None and value < lo) or (hi is not None and value > hi):
        raise ParameterError(f"{name}: {value} outside {rng}")
    return int(value)


def check_bool(name: str, value: Any) -> bool:
    """True or False, not 0/1: a switch written as a number is more likely a misplaced value."""
    if not isinstance(value, bool):
        raise ParameterError(f"{name}: {_short(value)} is not a bool (true or false)")
    return value


def check_choice(name: str, value: Any, choices: tuple[Any, ...]) -> Any:
    """One of ``choices``."""
    try:
        ok = value in choices
    except (TypeError, ValueError):  # an array compares elementwise: its truth value is ambiguous
        ok = False
    if not ok:
        raise ParameterError(f"{name}: {_short(value)} is not one of {', '.join(map(repr, choices))}")
    return value


def check_array(name: str, value: Any, shape: tuple[int, ...], *, lo: float | None = None,
                lo_open: bool = False, hi: float | None = None) -> NDArray[np.float64]:
    """A read-only float array of this shape, every element finite (and in [lo, inf) or (lo, inf),
    and at most hi)."""
    try:
        a = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:  # non-numeric, or ragged nested lists
        raise ParameterError(f"{name}: {_short(value)} is not an array of numbers of shape {shape}") from exc
    if a.shape != shape:
        raise ParameterError(f"{name}: expected shape {shape}, got {a.shape}")
    rng = fmt_range(lo, hi, lo_open=lo_open)
    if not np.all(np.isfinite(a)):
        raise _refuse(name, _short(a.tolist()), "has non-finite elements", rng)
    if (lo is not None and np.any(a <= lo if lo_open else a < lo)) or (hi is not None and np.any(a > hi)):
        raise ParameterError(f"{name}: {_short(a.tolist())} has elements outside {rng}")
    a.setflags(write=False)
    return a


def check_spd(name: str, value: Any) -> NDArray[np.float64]:
    """A symmetric positive definite 3x3 matrix (an inertia)."""
    a = check_array(name, value, (3, 3))
    if not np.allclose(a, a.T, rtol=0.0, atol=1e-12 * max(1.0, float(np.abs(a).max()))):
        raise ParameterError(f"{name}: inertia matrix must be symmetric, got {a.tolist()}")
    if np.min(np.linalg.eigvalsh(a)) <= 0.0:
        raise ParameterError(f"{name}: inertia matrix must be positive definite, got {a.tolist()}")
    return a


def check_name(name: str, known: Collection[str], what: str = "parameter") -> str:
    """``name`` if it is one of ``known``; else the error, with the closest names as a hint."""
    if name in known:
        return name
    close = difflib.get_close_matches(str(name), list(known), n=2)
    hint = f" (did you mean {' or '.join(close)}?)" if close else ""
    raise ParameterError(f"unknown {what} {_short(name)}{hint}")


def parse_number(name: str, text: str, **limits: Any) -> float:
    """A number from text (a command line's NAME=VALUE), checked by :func:`check_number` with ``limits``."""
    try:
        v = float(text)
    except ValueError:
        rng = fmt_range(limits.get("lo"), limits.get("hi"), lo_open=limits.get("lo_open", False),
                        hi_open=limits.get("hi_open", False), unit=limits.get("unit", ""))
        raise _refuse(name, _short(text), "is not a number", rng) from None
    return check_number(name, v, **limits)


class _Validated:
    """Mixin: from_dict with unknown-key detection, to_dict, replace."""

    @classmethod
    def from_dict(cls, data: dict[str, Any], prefix: str = ""):
        known = {f.name: f for f in fields(cls)}  # type: ignore[arg-type]
        unknown = set(data) - set(known)
        if unknown:
            raise ParameterError(f"{prefix or cls.__name__}: unknown field(s) {sorted(unknown)}")
        kwargs = {}
        for k, v in data.items():
            sub = _NESTED.get((cls.__name__, k))
            kwargs[k] = sub.from_dict(v, f"{prefix or cls.__name__}.{k}") if sub and isinstance(v, dict) else v
        missing = [f.name for f in known.values()
                   if f.name not in kwargs and f.default is dataclasses.MISSING
                   and f.default_factory is dataclasses.MISSING]
        if missing:
            raise ParameterError(f"{prefix or cls.__name__}: missing field(s) {missing}")
        return cls(**kwargs)

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for f in fields(self):  # type: ignore[arg-type]
            v = getattr(self, f.name)
            if isinstance(v, _Validated):
                out[f.name] = v.to_dict()
            elif isinstance(v, np.ndarray):
                out[f.name] = v.tolist()
            else:
                out[f.name] = v
        return out

    def replace(self, **changes: Any):
        return dataclasses.replace(self, **changes)  # type: ignore[type-var]


def _set(obj: Any, name: str, value: Any) -> None:
    object.__setattr__(obj, name, value)


@dataclass(frozen=True, eq=False)
class VehicleParams(_Validated):
    """Section II / V vehicle constants (SI units, base frame I_b, VA frames I_i)."""

    b_p: Any  # (3, 3) row i: leg extremity i in I_b [m]
    b_F: float  # thrust constant f = b_F * w3^2 [N s^2/rad^2]
    b_T: float  # propeller torque constant M_p = b_T F_p [m]
    d: float  # pivot -> VA CM distance along e_i3 [m]
    m_b: float  # base mass [kg]
    m_p: float  # one VA's mass [kg]
    J: Any  # base inertia about its CM in I_b [kg m^2]
    J_p: Any  # VA inertia about its CM in I_i [kg m^2]
    g: float = 9.81  # [m/s^2]
    rho: float = 1.225  # air density [kg/m^3]
    # Propeller spin sign along e_i3 (paper-notes E10), i.e. the direction the motors drive the
    # propellers; the plant's physics does not read it (f ~ w3^2, M_p = +b_T F_p either way), the
    # autopilot's model does. +1 is the printed model (M_p pushes along the spin: it injects
    # power); -1 is a dissipative propeller (the SITL vehicle). docs/model.md "Spin sign".
    spin_sign: int = 1

    def __post_init__(self) -> None:
        n = "VehicleParams"
        _set(self, "b_p", check_array(f"{n}.b_p", self.b_p, (3, 3)))
        for k in ("b_F", "b_T", "d", "m_b", "m_p", "g"):
            _set(self, k, check_positive(f"{n}.{k}", getattr(self, k)))
        _set(self, "rho", check_nonnegative(f"{n}.rho", self.rho))  # 0: no air, no drag
        _set(self, "J", check_spd(f"{n}.J", self.J))
        _set(self, "J_p", check_spd(f"{n}.J_p", self.J_p))
        check_choice(f"{n}.spin_sign", self.spin_sign, (-1, 1))

    @property
    def m_total(self) -> float:
        return self.m_b + 3.0 * self.m_p

    @property
    def m_p_vec(self) -> NDArray[np.float64]:
        """^m p = d e3 (eq. 3b)."""
        return np.array([0.0, 0.0, self.d])

    def with_errors(self, err: ModelErrors) -> VehicleParams:
        """The autopilot's model: this vehicle with Section V's relative parameter errors applied."""
        return self.replace(
            b_F=self.b_F * (1 + err.b_F), b_T=self.b_T * (1 + err.b_T), d=self.d * (1 + err.d),
            m_b=self.m_b * (1 + err.m_b), m_p=self.m_p * (1 + err.m_p), J_p=self.J_p * (1 + err.J_p),
            J=self.J * (1 + err.J),
        )


@dataclass(frozen=True, eq=False)
class ModelErrors(_Validated):
    """Relative errors of the autopilot's model (Section V: x_hat = x + e x)."""

    b_F: float = 0.0
    b_T: float = 0.0
    d: float = 0.0
    m_b: float = 0.0
    m_p: float = 0.0
    J_p: float = 0.0
    J: float = 0.0

    def __post_init__(self) -> None:
        for f in fields(self):
            # > -1: an error of -100 % would make the model's mass or inertia zero
            _set(self, f.name, check_number(f"ModelErrors.{f.name}", getattr(self, f.name), lo=-1.0, lo_open=True,
                                            hi=10.0))


@dataclass(frozen=True, eq=False)
class ActuatorLimits(_Validated):
    """Gimbal torque, propeller drive torque and rotor speed limits (off in the paper preset)."""

    enabled: bool = False
    gimbal_torque_max_nm: float = 0.5  # |u_1|, |u_2| per VA
    spin_torque_max_nm: float = 0.15  # |u_3|: motor drive torque (prop drag at 170 rad/s: 0.073)
    # |w_3|: 170 rad/s gives 9.85 N per rotor with the paper's b_F, a thrust-to-weight of 2.55.
    rotor_speed_max_rad_s: float = 170.0

    def __post_init__(self) -> None:
        check_bool("ActuatorLimits.enabled", self.enabled)
        for k in ("gimbal_torque_max_nm", "spin_torque_max_nm", "rotor_speed_max_rad_s"):
            _set(self, k, check_positive(f"ActuatorLimits.{k}", getattr(self, k)))


@dataclass(frozen=True, eq=False)
class GroundContact(_Validated):
    """Penalty ground contact at landing-gear feet fixed to the base (off in the paper preset).

    Normal force k * depth + c * depth_rate (never pulling), tangential force a regularised Coulomb
    friction mu * F_n * tanh(|v_t| / v_eps) along -v_t.
    """

    enabled: bool = False
    # Three landing-gear feet under the arm tips (tip-over at atan(0.112 / 0.15) = 37 deg), and
    # the three arm tips themselves, so a vehicle that does tip over rests on its arms instead of
    # sinking through the ground.
    feet_b: Any = ((0.194, -0.112, -0.15), (0.0, 0.224, -0.15), (-0.194, -0.112, -0.15),
                   (0.194, -0.112, 0.0), (0.0, 0.224, 0.0), (-0.194, -0.112, 0.0))
    stiffness_n_m: float = 2.0e4
    damping_n_s_m: float = 300.0
    friction_mu: float = 0.6
    v_eps_m_s: float = 0.02
    ground_z_m: float = 0.0

    def __post_init__(self) -> None:
        check_bool("GroundContact.enabled", self.enabled)
        try:
            feet = np.array(self.feet_b, dtype=float)
        except (TypeError, ValueError) as exc:
            raise ParameterError(f"GroundContact.feet_b: expected (n, 3) numbers, got {self.feet_b!r}") from exc
        if feet.ndim != 2 or feet.shape[1] != 3 or not 1 <= feet.shape[0] <= 6:
            raise ParameterError(f"GroundContact.feet_b: expected (n, 3) with 1 <= n <= 6, got {feet.shape}")
        _set(self, "feet_b", check_array("GroundContact.feet_b", feet, feet.shape))
        for k in ("stiffness_n_m", "damping_n_s_m", "v_eps_m_s"):
            _set(self, k, check_positive(f"GroundContact.{k}", getattr(self, k)))
        _set(self, "friction_mu", check_nonnegative("GroundContact.friction_mu", self.friction_mu))
        _set(self, "ground_z_m", check_finite("GroundContact.ground_z_m", self.ground_z_m))

    @property
    def rest_height_m(self) -> float:
        """Base CM height when resting level on the ground, on the lowest feet."""
        return self.ground_z_m - float(np.min(self.feet_b[:, 2]))


@dataclass(frozen=True, eq=False)
class SensorNoise(_Validated):
    """White Gaussian noise added to the published state (off in the paper preset)."""

    enabled: bool = False
    pos_std_m: float = 0.002
    vel_std_m_s: float = 0.005
    att_std_rad: float = 0.001
    rate_std_rad_s: float = 0.003
    va_att_std_rad: float = 0.0005
    va_rate_std_rad_s: float = 0.01
    seed: int = 1

    def __post_init__(self) -> None:
        check_bool("SensorNoise.enabled", self.enabled)
        for f in fields(self):
            if f.name.endswith(("_m", "_s", "_rad")):
                _set(self, f.name, check_nonnegative(f"SensorNoise.{f.name}", getattr(self, f.name)))
        check_int("SensorNoise.seed", self.seed)


@dataclass(frozen=True, eq=False)
class WindParams(_Validated):
    """The bounded Dryden-shaped gust model of docs/model.md ("fresh breeze"), or calm.

    Drag on the air-relative velocity in body axes F_D = 1/2 rho CdA o v_r |v_r|, M_D = r_cp x F_D.
    """

    kind: str = "fresh_breeze"  # or "calm"
    mean_speed_m_s: float = 9.77  # 19 kn
    toward_heading_rad: float = 0.0  # world-frame direction the wind blows toward, from E1 about E3
    gust_bound_m_s: Any = (1.0, 0.8, 0.5)  # along-wind, lateral, vertical
    scale_length_m: Any = (10.0, 5.0, 2.0)  # Dryden L_u, L_v, L_w
    n_freq: int = 24
    freq_min_rad_s: float = 0.05
    freq_max_rad_s: float = 20.0
    seed: int = 7
    cda_m2: Any = (0.012, 0.012, 0.024)
    r_cp_b_m: Any = (0.0, 0.0, 0.015)

    def __post_init__(self) -> None:
        n = "WindParams"
        check_choice(f"{n}.kind", self.kind, ("fresh_breeze", "calm"))
        _set(self, "mean_speed_m_s", check_nonnegative(f"{n}.mean_speed_m_s", self.mean_speed_m_s))
        _set(self, "toward_heading_rad", check_finite(f"{n}.toward_heading_rad", self.toward_heading_rad))
        for k in ("gust_bound_m_s", "cda_m2"):
            _set(self, k, check_array(f"{n}.{k}", getattr(self, k), (3,), lo=0.0))
        _set(self, "scale_length_m", check_array(f"{n}.scale_length_m", self.scale_length_m, (3,), lo=0.0,
                                                 lo_open=True))
        _set(self, "r_cp_b_m", check_array(f"{n}.r_cp_b_m", self.r_cp_b_m, (3,)))
        check_int(f"{n}.n_freq", self.n_freq, lo=1, hi=200)
        _set(self, "freq_min_rad_s", check_positive(f"{n}.freq_min_rad_s", self.freq_min_rad_s))
        # above freq_min_rad_s: the band's lower edge is the range's
        _set(self, "freq_max_rad_s", check_number(f"{n}.freq_max_rad_s", self.freq_max_rad_s, lo=self.freq_min_rad_s,
                                                  lo_open=True))
        check_int(f"{n}.seed", self.seed)


@dataclass(frozen=True, eq=False)
class HomePosition(_Validated):
    """Where world (0, 0, 0) is on the Earth, for the MAVLink edge (PX4 SITL's default home)."""

    lat_deg: float = 47.397742
    lon_deg: float = 8.545594
    alt_m: float = 488.0  # AMSL of the ground at the world origin

    def __post_init__(self) -> None:
        _set(self, "lat_deg", check_range("HomePosition.lat_deg", self.lat_deg, -90.0, 90.0, "deg"))
        _set(self, "lon_deg", check_range("HomePosition.lon_deg", self.lon_deg, -180.0, 180.0, "deg"))
        _set(self, "alt_m", check_number("HomePosition.alt_m", self.alt_m, lo=-500.0, lo_open=True, hi=9000.0,
                                         unit="m"))


# A LiPo cell's open-circuit voltage against its state of charge (0..1) [V], rested: the knee
# below 10 %, the plateau near 3.8 V, 4.2 V full (the common curve of hobby LiPo datasheets).
LIPO_OCV_SOC = (0.0, 0.05, 0.1, 0.15, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0)
LIPO_OCV_V = (3.27, 3.61, 3.69, 3.71, 3.73, 3.77, 3.79, 3.82, 3.87, 3.92, 3.97, 4.06, 4.20)


@dataclass(frozen=True, eq=False)
class BatteryParams(_Validated):
    """The pack and the power chain (plant/battery.py). Off (an ideal pack, as the paper's
    vehicle has) unless enabled: the paper's figures and the campaigns stay bit for bit.

    Electrical power = the rotors' shaft power / eta_rotor + the gimbal motors' / eta_gimbal +
    avionics_w; the pack is an open-circuit curve (per cell, ``ocv_v`` at ``ocv_soc``) behind
    an internal resistance. The rotors' top speed scales with the loaded voltage against a full
    pack's (a motor's no-load speed is Kv V)."""

    enabled: bool = False
    cells: int = 3  # in series
    capacity_mah: float = 1300.0
    r_int_ohm: float = 0.03  # the whole pack's
    eta_rotor: float = 0.75  # motor and ESC
    eta_gimbal: float = 0.5  # the gimbal servos
    avionics_w: float = 2.5  # flight computer, receivers, sensors
    ocv_soc: Any = LIPO_OCV_SOC
    ocv_v: Any = LIPO_OCV_V
    v_noise_v: float = 0.005  # the reading's noise (the power module's ADC), 1 sigma
    i_noise_a: float = 0.02
    seed: int = 3

    def __post_init__(self) -> None:
        n = "BatteryParams"
        check_bool(f"{n}.enabled", self.enabled)
        check_int(f"{n}.cells", self.cells, lo=1, hi=14)
        _set(self, "capacity_mah", check_number(f"{n}.capacity_mah", self.capacity_mah, lo=1.0, hi=1e6, unit="mAh"))
        _set(self, "r_int_ohm", check_number(f"{n}.r_int_ohm", self.r_int_ohm, lo=1e-5, hi=10.0, unit="ohm"))
        for k in ("eta_rotor", "eta_gimbal"):
            _set(self, k, check_number(f"{n}.{k}", getattr(self, k), lo=0.0, lo_open=True, hi=1.0))
        for k in ("avionics_w", "v_noise_v", "i_noise_a"):
            _set(self, k, check_nonnegative(f"{n}.{k}", getattr(self, k)))
        try:
            soc = np.array(self.ocv_soc, dtype=float)
        except (TypeError, ValueError):
            soc = None
        if soc is None or soc.ndim != 1 or soc.size < 2:
            raise ParameterError(f"{n}.ocv_soc: a table of at least two states of charge, got {_short(self.ocv_soc)}")
        soc = check_array(f"{n}.ocv_soc", soc, (soc.size,), lo=0.0, hi=1.0)
        v = check_array(f"{n}.ocv_v", self.ocv_v, (soc.size,), lo=2.0, hi=5.0)
        if soc[0] != 0.0 or soc[-1] != 1.0 or np.any(np.diff(soc) <= 0.0):
            raise ParameterError(f"{n}.ocv_soc: must rise strictly from 0 to 1, got {soc.tolist()}")
        if np.any(np.diff(v) < 0.0):
            raise ParameterError(f"{n}.ocv_v: must not fall as the charge rises, got {v.tolist()}")
        _set(self, "ocv_soc", soc)
        _set(self, "ocv_v", v)
        check_int(f"{n}.seed", self.seed)

    @property
    def v_full(self) -> float:
        """A full pack's open-circuit voltage [V]."""
        return float(self.ocv_v[-1]) * self.cells


@dataclass(frozen=True, eq=False)
class PlantConfig(_Validated):
    """Everything the plant process needs: truth vehicle, options and the integrator step."""

    vehicle: VehicleParams
    limits: ActuatorLimits = field(default_factory=ActuatorLimits)
    contact: GroundContact = field(default_factory=GroundContact)
    noise: SensorNoise = field(default_factory=SensorNoise)
    wind: WindParams = field(default_factory=lambda: WindParams(kind="calm"))
    home: HomePosition = field(default_factory=HomePosition)
    battery: BatteryParams = field(default_factory=BatteryParams)
    # RK4 step. 0.5 ms: the VA loop's closed-loop poles sit near 144 and 300 1/s with nutation up to
    # 300 rad/s in the paper's transient; 0.5 ms reproduces the 0.25 ms transient, 1 ms moves its
    # peaks by ~1 % (docs/model.md, "Numerics").
    step_s: float = 0.0005

    def __post_init__(self) -> None:
        for k, t in (("vehicle", VehicleParams), ("limits", ActuatorLimits), ("contact", GroundContact),
                     ("noise", SensorNoise), ("wind", WindParams), ("home", HomePosition),
                     ("battery", BatteryParams)):
            if not isinstance(getattr(self, k), t):
                raise ParameterError(f"PlantConfig.{k}: expected {t.__name__}, got {type(getattr(self, k)).__name__}")
        _set(self, "step_s", check_number("PlantConfig.step_s", self.step_s, lo=0.0, lo_open=True, hi=0.01, unit="s"))


_NESTED: dict[tuple[str, str], type[_Validated]] = {
    ("PlantConfig", "vehicle"): VehicleParams,
    ("PlantConfig", "limits"): ActuatorLimits,
    ("PlantConfig", "contact"): GroundContact,
    ("PlantConfig", "noise"): SensorNoise,
    ("PlantConfig", "wind"): WindParams,
    ("PlantConfig", "home"): HomePosition,
    ("PlantConfig", "battery"): BatteryParams,
}

# --- Section V ---------------------------------------------------------------------------------


def paper_vehicle(spin_sign: int = 1) -> VehicleParams:
    """The vehicle of Section V.

    spin_sign +1 is the printed model (positive spin with M_p = +b_T F_p, eq. (2), (11)): the
    paper's numbers, in particular the no-wind steady state, rely on it, because the spin loop's
    b_T b_F error then cancels the m_p error in the thrust (docs/model.md, "Spin sign"). The
    flyable SITL vehicle uses the dissipative -1.
    """
    return VehicleParams(spin_sign=spin_sign,
        b_p=((0.1940, -0.1120, 0.0), (0.0, 0.2240, 0.0), (-0.1940, -0.1120, 0.0)),
        b_F=3.409e-4, b_T=7.444e-3, d=0.014, m_b=1.0, m_p=0.060,
        J=np.diag([0.0205, 0.0211, 0.0344]), J_p=np.diag([0.1341, 0.1341, 0.0919]) * 1e-4,
    )


def paper_model_errors() -> ModelErrors:
    """Section V's parameter errors of the controller's model."""
    return ModelErrors(b_F=0.033, b_T=0.033, d=0.01, m_b=0.01, m_p=0.33, J_p=0.33)


def paper_plant(wind: bool = True, step_s: float = 0.0005) -> PlantConfig:
    """Section V: no contact, no limits, no noise; the fresh-breeze wind unless ``wind`` is False."""
    return PlantConfig(vehicle=paper_vehicle(), wind=WindParams(kind="fresh_breeze" if wind else "calm"),
                       step_s=step_s)


def sitl_vehicle() -> VehicleParams:
    """The SITL vehicle: Section V's, with dissipative propellers (spin_sign -1)."""
    return paper_vehicle(spin_sign=-1)


def sitl_plant(wind: bool = False, step_s: float = 0.0005) -> PlantConfig:
    """The flyable SITL vehicle: ground contact and realistic actuator limits on."""
    return PlantConfig(vehicle=paper_vehicle(spin_sign=-1), limits=ActuatorLimits(enabled=True),
                       contact=GroundContact(enabled=True),
                       wind=WindParams(kind="fresh_breeze" if wind else "calm"), step_s=step_s)


def load_plant_config(path: str | Path) -> PlantConfig:
    """Read a PlantConfig from TOML (tables [vehicle], [limits], [contact], [noise], [wind])."""
    with open(path, "rb") as fh:
        data = tomllib.load(fh)
    if "vehicle" not in data:
        data["vehicle"] = paper_vehicle().to_dict()
    elif isinstance(data["vehicle"], dict):
        data["vehicle"] = {**paper_vehicle().to_dict(), **data["vehicle"]}
    return PlantConfig.from_dict(data)
