"""Sensor noise on the published state (the integrated state stays exact): SensorNoise options.

White Gaussian noise on position, velocity and rates; attitudes are perturbed by a small random
rotation (so they stay on SO(3)). Seeded, so a run is reproducible.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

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
        m[0:3] += r.normal(0.0, p.pos_std_m, 3)
        m[3:7] = self._rot(y[3:7], p.att_std_rad)
        m[7:10] += r.normal(0.0, p.vel_std_m_s, 3)
        m[10:13] += r.normal(0.0, p.rate_std_rad_s, 3)
        for i in range(3):
            o = 13 + 7 * i
            m[o:o + 4] = self._rot(y[o:o + 4], p.va_att_std_rad)
            m[o + 4:o + 7] += r.normal(0.0, p.va_rate_std_rad_s, 3)
        return m
