"""The autopilot's own parameters: its model of the vehicle and the controller gains.

The model is separate from the plant's truth (Section V applies its parameter errors here). The
gains are Section V's, read as in docs/model.md ("Gains", paper-notes E7): the printed diagonals
are the total gains K_Q = k_R + c_2 k_Q and K_omega = k_omega + k_Omega, and c_x = 1. Their values
are written once, as the defaults of the run-time parameters (autopilot/params.py: ATT_KQ_*,
ATT_KW_*, POS_KX, POS_KV, VA_GAMMA, VA_LAMBDA, VA_ETA), which ControllerGains' defaults read.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, fields
from enum import StrEnum
from typing import NamedTuple

import numba
import numpy as np
from numpy.typing import NDArray

from autopilot.params import BY_NAME as _PARAMS
from tricopter_common.params import (
    ParameterError,
    VehicleParams,
    _set,
    _Validated,
    check_array,
    check_nonnegative,
    check_positive,
    paper_model_errors,
    paper_vehicle,
)


def _default(name: str) -> float:
    """A gain's printed value: its parameter's default (autopilot/params.py, the one place it is written)."""
    return float(_PARAMS[name].default)


@dataclass(frozen=True, eq=False)
class ControllerGains(_Validated):
    """Gains of (9) (pose) and (16)-(18) (vectoring)."""

    K_Q: tuple = tuple(_default(f"ATT_KQ_{a}") for a in "XYZ")  # k_R + c_2 k_Q, torque-level [N m]
    K_omega: tuple = tuple(_default(f"ATT_KW_{a}") for a in "XYZ")  # k_omega + k_Omega [N m s]
    k_x: float = _default("POS_KX")
    k_v: float = _default("POS_KV")
    c_x: float = 1.0
    gamma: float = _default("VA_GAMMA")
    Lambda: float = _default("VA_LAMBDA")
    eta: float = _default("VA_ETA")
    # Low-pass time constant of the backward-difference derivative of the spin command
    # (docs/model.md, "Spin-rate feed-forward"): unfiltered it is unstable at high control rates.
    spin_filter_tau_s: float = 0.005

    def __post_init__(self) -> None:
        n = "ControllerGains"
        for k in ("K_Q", "K_omega"):
            _set(self, k, check_array(f"{n}.{k}", getattr(self, k), (3,), lo=0.0, lo_open=True))
        for f in fields(self):
            if f.name == "spin_filter_tau_s":  # 0: no filter
                _set(self, f.name, check_nonnegative(f"{n}.{f.name}", self.spin_filter_tau_s))
            elif f.name not in ("K_Q", "K_omega"):
                _set(self, f.name, check_positive(f"{n}.{f.name}", getattr(self, f.name)))


class ControllerKernel(NamedTuple):
    """Model + gains packed for the JIT kernels (hats: the autopilot's estimates)."""

    m_b: float
    m_p: float
    d: float
    b_F: float
    b_T: float
    g: float
    spin_sign: float
    J: NDArray[np.float64]
    J_p: NDArray[np.float64]
    J_p_inv: NDArray[np.float64]
    b_p: NDArray[np.float64]
    K_Q: NDArray[np.float64]
    K_w: NDArray[np.float64]
    k_x: float
    k_v: float
    c_x: float
    gamma: float
    Lam: float
    eta: float
    tau_spin: float


def pack_controller(model: VehicleParams, gains: ControllerGains) -> ControllerKernel:
    """The kernels' copy: floats and writable C-contiguous arrays, so every model and set of gains
    packs to the same numba type (:func:`kernel_type`)."""
    f, a = float, functools.partial(np.array, dtype=float)  # a: a writable copy
    return ControllerKernel(
        f(model.m_b), f(model.m_p), f(model.d), f(model.b_F), f(model.b_T), f(model.g), f(model.spin_sign),
        a(model.J), a(model.J_p), np.linalg.inv(model.J_p), a(model.b_p), a(gains.K_Q), a(gains.K_omega),
        f(gains.k_x), f(gains.k_v), f(gains.c_x), f(gains.gamma), f(gains.Lambda), f(gains.eta),
        f(gains.spin_filter_tau_s),
    )


@functools.cache
def kernel_type() -> numba.types.Type:
    """The numba type of a ControllerKernel (the kernels' signatures)."""
    return numba.typeof(pack_controller(paper_vehicle(), ControllerGains()))


def paper_controller_model() -> VehicleParams:
    """Section V: the autopilot's model is the truth with the printed parameter errors."""
    return paper_vehicle().with_errors(paper_model_errors())


# The paper's k_v = 20 1/s (critical damping of k_x = 100) leaves the hover unstable when the
# model's propeller mass or inertia is 20-33 % low (a VA oscillation that grows from rest); 15 1/s
# (damping ratio 0.75) holds over every corner of Section V's error box: docs/campaigns.md.
ROBUST_K_V = 15.0
# The paper's Lambda = 360000 with eta = 1200 makes a VA's pointing error decay at Lambda/eta =
# 300 1/s on the sliding surface (16), faster than the surface itself is reached (gamma = 144 1/s);
# at 1 kHz that leaves the VA loop little margin for the period's delay, and in 2 of 2000 runs a
# VA whose spin fell during the transient tumbled. Lambda/eta = 150 1/s, about gamma, recovered
# 3000 of 3000 (seeds 1-3) with the settle times unchanged: docs/campaigns.md.
ROBUST_LAMBDA = 180000.0


class GainSet(StrEnum):
    """Named controller gains: the paper's printed ones, or those with the campaigns' fixes (k_v, Lambda)."""

    PAPER = "paper"
    ROBUST = "robust"


GAIN_SETS = {GainSet.PAPER: ControllerGains,
             GainSet.ROBUST: lambda: ControllerGains(k_v=ROBUST_K_V, Lambda=ROBUST_LAMBDA)}


def gain_set(name: GainSet | str) -> ControllerGains:
    """The gains of a named set (ParameterError for an unknown name)."""
    try:
        return GAIN_SETS[GainSet(name)]()
    except ValueError:
        raise ParameterError(f"gains: {name!r} is not one of {[g.value for g in GainSet]}") from None
