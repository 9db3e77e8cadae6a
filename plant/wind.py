"""Wind: the bounded, Dryden-shaped "fresh breeze" standing in for the paper's reference [11].

Reference [11] is not available; docs/model.md ("Wind") gives the model used instead. The wind
velocity in the world frame is

    w(t) = U e_along + A [u_g(t); v_g(t); w_g(t)],   A = [e_along, e_lateral, E3]

with each gust component a sum of sinusoids at log-spaced frequencies whose amplitudes follow the
Dryden spectrum and add up to the component's bound, so |gust_j(t)| <= bound_j for all t. Phases
come from a seeded generator: the same seed gives the same wind. The loads on the base
(F_D, M_D of eqs. (4a)-(4b)) are computed from this velocity in :mod:`plant.dynamics`.
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import numba
import numpy as np
from numpy.typing import NDArray

from tricopter_common.jit import kernel
from tricopter_common.params import WindParams


class WindTable(NamedTuple):
    """Packed wind model for the JIT kernels."""

    mean_w: NDArray[np.float64]  # (3,) mean wind velocity, world [m/s]
    axes_w: NDArray[np.float64]  # (3, 3) columns: along-wind, lateral, vertical unit vectors, world
    omega: NDArray[np.float64]  # (3, n) [rad/s]
    amp: NDArray[np.float64]  # (3, n) [m/s]
    phase: NDArray[np.float64]  # (3, n) [rad]


def dryden_psd(omega: NDArray[np.float64], length_m: float, airspeed_m_s: float,
               longitudinal: bool) -> NDArray[np.float64]:
    """Dryden power spectral density shape (unit variance) at temporal frequency omega."""
    x = length_m * omega / airspeed_m_s
    if longitudinal:
        return (2.0 * length_m / (math.pi * airspeed_m_s)) / (1.0 + x * x)
    return (length_m / (math.pi * airspeed_m_s)) * (1.0 + 3.0 * x * x) / (1.0 + x * x) ** 2


def build_wind_table(p: WindParams) -> WindTable:
    """Frequencies, bounded amplitudes and seeded phases of the gust model."""
    n = p.n_freq
    if p.kind == "calm":
        z = np.zeros((3, 1))
        return WindTable(np.zeros(3), np.eye(3), z.copy(), z.copy(), z.copy())
    along = np.array([math.cos(p.toward_heading_rad), math.sin(p.toward_heading_rad), 0.0])
    lateral = np.cross(np.array([0.0, 0.0, 1.0]), along)
    axes = np.column_stack([along, lateral, [0.0, 0.0, 1.0]])
    omega = np.geomspace(p.freq_min_rad_s, p.freq_max_rad_s, n)
    dln = math.log(p.freq_max_rad_s / p.freq_min_rad_s) / max(n - 1, 1)
    airspeed = max(p.mean_speed_m_s, 1.0)
    rng = np.random.default_rng(p.seed)
    om = np.empty((3, n))
    amp = np.empty((3, n))
    ph = np.empty((3, n))
    for j in range(3):
        psd = dryden_psd(omega, float(p.scale_length_m[j]), airspeed, longitudinal=(j == 0))
        a = np.sqrt(2.0 * psd * omega * dln)  # sinusoid amplitude for the band around omega_k
        total = a.sum()
        amp[j] = a * (p.gust_bound_m_s[j] / total) if total > 0 else 0.0
        om[j] = omega
        ph[j] = rng.uniform(0.0, 2.0 * math.pi, n)
    return WindTable(along * p.mean_speed_m_s, axes, om, amp, ph)


@functools.cache
def table_type() -> numba.types.Type:
    """The numba type of a WindTable (calm or not, the same)."""
    return numba.typeof(build_wind_table(WindParams()))


@kernel("(f8, W)", types={"W": table_type})
def wind_velocity_w(t: float, wt: WindTable):
    """Wind velocity in the world frame at time t [s], as a 3-tuple."""
    g0 = 0.0
    g1 = 0.0
    g2 = 0.0
    n = wt.omega.shape[1]
    for k in range(n):
        g0 += wt.amp[0, k] * math.sin(wt.omega[0, k] * t + wt.phase[0, k])
        g1 += wt.amp[1, k] * math.sin(wt.omega[1, k] * t + wt.phase[1, k])
        g2 += wt.amp[2, k] * math.sin(wt.omega[2, k] * t + wt.phase[2, k])
    a = wt.axes_w
    return (
        wt.mean_w[0] + a[0, 0] * g0 + a[0, 1] * g1 + a[0, 2] * g2,
        wt.mean_w[1] + a[1, 0] * g0 + a[1, 1] * g1 + a[1, 2] * g2,
        wt.mean_w[2] + a[2, 0] * g0 + a[2, 1] * g1 + a[2, 2] * g2,
    )


def wind_series_w(t: NDArray[np.float64], wt: WindTable) -> NDArray[np.float64]:
    """Vectorised wind velocity (len(t), 3) for plots and tests."""
    t = np.asarray(t, dtype=float)
    g = np.einsum("jk,jtk->tj", wt.amp, np.sin(wt.omega[:, None, :] * t[None, :, None] + wt.phase[:, None, :]))
    return wt.mean_w[None, :] + g @ wt.axes_w.T
