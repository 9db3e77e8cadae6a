"""Vehicle, actuator, contact, sensor and wind parameters: typed, validated presets.

This is the one place where the vehicle's numbers live. The plant takes them as truth; the
autopilot holds its own :class:`VehicleParams` (usually the truth with the paper's parameter
errors applied, see :meth:`VehicleParams.with_errors`).

Every dataclass validates itself on construction and raises :class:`ParameterError` naming the
offending field, so a bad preset or file fails at load time, never mid-flight.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray


class ParameterError(ValueError):
    """A parameter is missing, of the wrong shape, non-finite or out of range."""


def _arr(name: str, value: Any, shape: tuple[int, ...]) -> NDArray[np.float64]:
    try:
        a = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ParameterError(f"{name}: not numeric ({value!r})") from exc
    if a.shape != shape:
        raise ParameterError(f"{name}: expected shape {shape}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ParameterError(f"{name}: must be finite, got {a.tolist()}")
    a.setflags(write=False)
    return a


def _num(name: str, value: Any, *, lo: float | None = None, lo_open: bool = True,
         hi: float | None = None) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise ParameterError(f"{name}: must be a number, got {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise ParameterError(f"{name}: must be finite, got {v}")
    if lo is not None and (v <= lo if lo_open else v < lo):
        raise ParameterError(f"{name}: must be {'>' if lo_open else '>='} {lo}, got {v}")
    if hi is not None and v > hi:
        raise ParameterError(f"{name}: must be <= {hi}, got {v}")
    return v


def _spd(name: str, value: Any) -> NDArray[np.float64]:
    a = _arr(name, value, (3, 3))
    if not np.allclose(a, a.T, rtol=0.0, atol=1e-12 * max(1.0, float(np.abs(a).max()))):
        raise ParameterError(f"{name}: inertia matrix must be symmetric, got {a.tolist()}")
    if np.min(np.linalg.eigvalsh(a)) <= 0.0:
        raise ParameterError(f"{name}: inertia matrix must be positive definite, got {a.tolist()}")
    return a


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
        _set(self, "b_p", _arr(f"{n}.b_p", self.b_p, (3, 3)))
        for k in ("b_F", "b_T", "d", "m_b", "m_p", "g"):
            _set(self, k, _num(f"{n}.{k}", getattr(self, k), lo=0.0))
        _set(self, "rho", _num(f"{n}.rho", self.rho, lo=0.0, lo_open=False))
        _set(self, "J", _spd(f"{n}.J", self.J))
        _set(self, "J_p", _spd(f"{n}.J_p", self.J_p))
        if self.spin_sign not in (-1, 1):
            raise ParameterError(f"{n}.spin_sign: must be -1 or +1, got {self.spin_sign!r}")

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
            _set(self, f.name, _num(f"ModelErrors.{f.name}", getattr(self, f.name), lo=-1.0, hi=10.0))


@dataclass(frozen=True, eq=False)
class ActuatorLimits(_Validated):
    """Gimbal torque, propeller drive torque and rotor speed limits (off in the paper preset)."""

    enabled: bool = False
    gimbal_torque_max_nm: float = 0.5  # |u_1|, |u_2| per VA
    spin_torque_max_nm: float = 0.15  # |u_3|: motor drive torque (prop drag at 170 rad/s: 0.073)
    # |w_3|: 170 rad/s gives 9.85 N per rotor with the paper's b_F, a thrust-to-weight of 2.55.
    rotor_speed_max_rad_s: float = 170.0

    def __post_init__(self) -> None:
        if not isinstance(self.enabled, bool):
            raise ParameterError(f"ActuatorLimits.enabled: must be a bool, got {self.enabled!r}")
        for k in ("gimbal_torque_max_nm", "spin_torque_max_nm", "rotor_speed_max_rad_s"):
            _set(self, k, _num(f"ActuatorLimits.{k}", getattr(self, k), lo=0.0))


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
        if not isinstance(self.enabled, bool):
            raise ParameterError(f"GroundContact.enabled: must be a bool, got {self.enabled!r}")
        try:
            feet = np.array(self.feet_b, dtype=float)
        except (TypeError, ValueError) as exc:
            raise ParameterError(f"GroundContact.feet_b: expected (n, 3) numbers, got {self.feet_b!r}") from exc
        if feet.ndim != 2 or feet.shape[1] != 3 or not 1 <= feet.shape[0] <= 6:
            raise ParameterError(f"GroundContact.feet_b: expected (n, 3) with 1 <= n <= 6, got {feet.shape}")
        _set(self, "feet_b", _arr("GroundContact.feet_b", feet, feet.shape))
        for k in ("stiffness_n_m", "damping_n_s_m", "v_eps_m_s"):
            _set(self, k, _num(f"GroundContact.{k}", getattr(self, k), lo=0.0))
        _set(self, "friction_mu", _num("GroundContact.friction_mu", self.friction_mu, lo=0.0, lo_open=False))
        _set(self, "ground_z_m", _num("GroundContact.ground_z_m", self.ground_z_m))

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
        if not isinstance(self.enabled, bool):
            raise ParameterError(f"SensorNoise.enabled: must be a bool, got {self.enabled!r}")
        for f in fields(self):
            if f.name.endswith(("_m", "_s", "_rad")):
                _set(self, f.name, _num(f"SensorNoise.{f.name}", getattr(self, f.name), lo=0.0, lo_open=False))
        if not isinstance(self.seed, int) or isinstance(self.seed, bool):
            raise ParameterError(f"SensorNoise.seed: must be an int, got {self.seed!r}")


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
        if self.kind not in ("fresh_breeze", "calm"):
            raise ParameterError(f"{n}.kind: must be 'fresh_breeze' or 'calm', got {self.kind!r}")
        _set(self, "mean_speed_m_s", _num(f"{n}.mean_speed_m_s", self.mean_speed_m_s, lo=0.0, lo_open=False))
        _set(self, "toward_heading_rad", _num(f"{n}.toward_heading_rad", self.toward_heading_rad))
        for k in ("gust_bound_m_s", "cda_m2"):
            a = _arr(f"{n}.{k}", getattr(self, k), (3,))
            if np.any(a < 0):
                raise ParameterError(f"{n}.{k}: must be >= 0, got {a.tolist()}")
            _set(self, k, a)
        a = _arr(f"{n}.scale_length_m", self.scale_length_m, (3,))
        if np.any(a <= 0):
            raise ParameterError(f"{n}.scale_length_m: must be > 0, got {a.tolist()}")
        _set(self, "scale_length_m", a)
        _set(self, "r_cp_b_m", _arr(f"{n}.r_cp_b_m", self.r_cp_b_m, (3,)))
        if not isinstance(self.n_freq, int) or isinstance(self.n_freq, bool) or not 1 <= self.n_freq <= 200:
            raise ParameterError(f"{n}.n_freq: must be an int in [1, 200], got {self.n_freq!r}")
        _set(self, "freq_min_rad_s", _num(f"{n}.freq_min_rad_s", self.freq_min_rad_s, lo=0.0))
        _set(self, "freq_max_rad_s", _num(f"{n}.freq_max_rad_s", self.freq_max_rad_s, lo=self.freq_min_rad_s))
        if not isinstance(self.seed, int) or isinstance(self.seed, bool):
            raise ParameterError(f"{n}.seed: must be an int, got {self.seed!r}")


@dataclass(frozen=True, eq=False)
class HomePosition(_Validated):
    """Where world (0, 0, 0) is on the Earth, for the MAVLink edge (PX4 SITL's default home)."""

    lat_deg: float = 47.397742
    lon_deg: float = 8.545594
    alt_m: float = 488.0  # AMSL of the ground at the world origin

    def __post_init__(self) -> None:
        _set(self, "lat_deg", _num("HomePosition.lat_deg", self.lat_deg, lo=-90.0, lo_open=False, hi=90.0))
        _set(self, "lon_deg", _num("HomePosition.lon_deg", self.lon_deg, lo=-180.0, lo_open=False, hi=180.0))
        _set(self, "alt_m", _num("HomePosition.alt_m", self.alt_m, lo=-500.0, hi=9000.0))


@dataclass(frozen=True, eq=False)
class PlantConfig(_Validated):
    """Everything the plant process needs: truth vehicle, options and the integrator step."""

    vehicle: VehicleParams
    limits: ActuatorLimits = field(default_factory=ActuatorLimits)
    contact: GroundContact = field(default_factory=GroundContact)
    noise: SensorNoise = field(default_factory=SensorNoise)
    wind: WindParams = field(default_factory=lambda: WindParams(kind="calm"))
    home: HomePosition = field(default_factory=HomePosition)
    # RK4 step. 0.5 ms: the VA loop's closed-loop poles sit near 144 and 300 1/s with nutation up to
    # 300 rad/s in the paper's transient; 0.5 ms reproduces the 0.25 ms transient, 1 ms moves its
    # peaks by ~1 % (docs/model.md, "Numerics").
    step_s: float = 0.0005

    def __post_init__(self) -> None:
        for k, t in (("vehicle", VehicleParams), ("limits", ActuatorLimits), ("contact", GroundContact),
                     ("noise", SensorNoise), ("wind", WindParams), ("home", HomePosition)):
            if not isinstance(getattr(self, k), t):
                raise ParameterError(f"PlantConfig.{k}: expected {t.__name__}, got {type(getattr(self, k)).__name__}")
        _set(self, "step_s", _num("PlantConfig.step_s", self.step_s, lo=0.0, hi=0.01))


_NESTED: dict[tuple[str, str], type[_Validated]] = {
    ("PlantConfig", "vehicle"): VehicleParams,
    ("PlantConfig", "limits"): ActuatorLimits,
    ("PlantConfig", "contact"): GroundContact,
    ("PlantConfig", "noise"): SensorNoise,
    ("PlantConfig", "wind"): WindParams,
    ("PlantConfig", "home"): HomePosition,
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
