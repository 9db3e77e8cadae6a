"""Sensor noise on the published state (the integrated state stays exact): SensorNoise options.

White Gaussian noise on position, velocity and rates; attitudes are perturbed by a small random
rotation (so they stay on SO(3)). Seeded, so a run is reproducible.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from tricopter_common.layout import N_VA, STATE, va_q, va_w
from tricopter_common.params import SensorNoise


class Sensors:
    def __init__(self, p: SensorNoise) -> None:
        self.p = p
        self.rng = np.random.default_rng(p.seed)

    def _rot(self, q: NDArray[np.float64], std: float) -> NDArray[np.float64]:
        dq = np.concatenate([[1.0], 0.5 * self.rng.normal(0.0, std, 3)])
        w1, v1 = q[0], q[1:]
        w2, v2 = dq[0], dq[1:]
        out = np.concatenate([[w1 * w2 - v1 @ v2], w1 * v2 + w2 * v1 + np.cross(v1, v2)])
        return out / np.linalg.norm(out)

    def measure(self, y: NDArray[np.float64]) -> NDArray[np.float64]:
        p, r = self.p, self.rng
        m = y.copy()
        m[STATE.X] += r.normal(0.0, p.pos_std_m, 3)
        m[STATE.Q] = self._rot(y[STATE.Q], p.att_std_rad)
        m[STATE.V] += r.normal(0.0, p.vel_std_m_s, 3)
        m[STATE.W] += r.normal(0.0, p.rate_std_rad_s, 3)
        for i in range(N_VA):
            m[va_q(i)] = self._rot(y[va_q(i)], p.va_att_std_rad)
            m[va_w(i)] += r.normal(0.0, p.va_rate_std_rad_s, 3)
        return m
