"""Momentum and energy of the multibody state (numpy; for tests, benchmarks and logs)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from plant.dynamics import PlantKernel
from plant.state import unpack


def va_kinematics(y: NDArray[np.float64], P: PlantKernel):
    """World positions and velocities of the three VA CMs, and their world rotations R_wi."""
    s = unpack(y)
    Q, x, v, w = s["R_wb"], s["x"], s["v"], s["omega_b"]
    p = np.array([0.0, 0.0, P.d])
    out = []
    for i in range(3):
        Qi, wi = s["R_bi"][i], s["omega_m"][i]
        xi = x + Q @ (P.b_p[i] + Qi @ p)
        vi = v + Q @ (np.cross(w, P.b_p[i]) + Qi @ np.cross(wi, p))
        out.append((xi, vi, Q @ Qi, wi))
    return s, out


def linear_momentum(y: NDArray[np.float64], P: PlantKernel) -> NDArray[np.float64]:
    s, vas = va_kinematics(y, P)
    return P.m_b * s["v"] + sum(P.m_p * vi for _, vi, _, _ in vas)


def angular_momentum(y: NDArray[np.float64], P: PlantKernel) -> NDArray[np.float64]:
    """About the world origin, in world axes."""
    s, vas = va_kinematics(y, P)
    L = P.m_b * np.cross(s["x"], s["v"]) + s["R_wb"] @ P.J @ s["omega_b"]
    for xi, vi, Ri, wi in vas:
        L = L + P.m_p * np.cross(xi, vi) + Ri @ P.J_p @ wi
    return L


def kinetic_energy(y: NDArray[np.float64], P: PlantKernel) -> float:
    s, vas = va_kinematics(y, P)
    T = 0.5 * P.m_b * s["v"] @ s["v"] + 0.5 * s["omega_b"] @ P.J @ s["omega_b"]
    for _, vi, _, wi in vas:
        T += 0.5 * P.m_p * vi @ vi + 0.5 * wi @ P.J_p @ wi
    return float(T)
