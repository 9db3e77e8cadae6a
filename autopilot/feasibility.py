"""What the rotors can hold: the thrusts a pose and an acceleration ask of them, against the spin
limit (docs/feasibility.md).

At rest at attitude R_wb (the base not turning, the VAs still), accelerating at a_w, the
allocation (8) asks the rotors for the minimum-norm thrusts F = A^# w with

    w = [R_wb^T (m_b a_w + m g E3); 0],   m = m_b + 3 m_p,

the same wrench as the controller's (8) with w_r' = 0 and H = 0. A rotor's thrust is b_F w_3^2
(eq. (2)), so the spin limit w_max bounds each |F_i| by F_max = b_F w_max^2. The margin is
1 - max_i |F_i| / F_max: 1 asks nothing, 0 is at the limit, below 0 it cannot be held. Along
a direction d, F is affine in the acceleration's size s (F(s) = F_0 + s F_1), so the largest
attainable acceleration is where the first rotor reaches F_max, a quadratic in s per rotor.

Numpy, off the control loop: the flight manager checks setpoints with it and the node reports it
at the status rate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from autopilot.allocation import F_MIN_N, allocation_matrix
from tricopter_common.params import VehicleParams

E3 = np.array([0.0, 0.0, 1.0])
# world directions of the largest-acceleration report: up, down, +x, -x, +y, -y (ENU)
ONE_PASS_HOVER_SHARE = 0.2  # of F_max^2: max_acceleration_both_ways trusts its one pass below that
DIRECTIONS_W = np.array([[0, 0, 1], [0, 0, -1], [1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0]], dtype=float)


@dataclass(frozen=True)
class Feasibility:
    """The thrusts a static pose asks for, against the limit."""

    margin: float  # 1 - max |F_i| / F_max (< 0: infeasible)
    thrust_n: tuple[float, float, float]  # |F_i| per rotor [N]
    f_max_n: float  # b_F w_max^2 [N]

    @property
    def worst(self) -> int:
        """The rotor nearest its limit (0, 1, 2)."""
        return int(np.argmax(self.thrust_n))

    def reason(self) -> str:
        """Why it cannot be held, for a status text ('' if it can; short: a STATUSTEXT has 50
        characters, and a refusal's prefix takes up to 20)."""
        if self.margin >= 0.0:
            return ""
        i = self.worst
        return f"rotor {i} needs {self.thrust_n[i]:.2f} N > {self.f_max_n:.2f} N"


class FeasibilityModel:
    """The autopilot's model (its VehicleParams) and a spin limit [rad/s]."""

    def __init__(self, model: VehicleParams, w_max_rad_s: float) -> None:
        self.model = model
        self.w_max = float(w_max_rad_s)

    @property
    def f_max_n(self) -> float:
        return self.model.b_F * self.w_max ** 2  # eq. (2)

    @property
    def force_full_scale_n(self) -> float:
        """What a force setpoint's 1 is: the three rotors' limits together, 3 b_F w_max^2 (never
        quite reached: the drag torque takes some of it)."""
        return 3.0 * self.f_max_n

    def _matrix(self, R_wb: NDArray[np.float64], F_guess: NDArray[np.float64] | None) -> NDArray[np.float64]:
        """A of (8), A_i = Q_i ^m p + ^b p_i with each VA pointing along its thrust (the guess's;
        at first along the vertical, R_wb^T E3)."""
        m = self.model
        up_b = R_wb.T @ E3
        A_i = np.empty((3, 3))
        for i in range(3):
            f = None if F_guess is None else F_guess[i]
            q = f / np.linalg.norm(f) if f is not None and np.linalg.norm(f) > F_MIN_N else up_b
            A_i[i] = m.b_p[i] + m.d * q
        return allocation_matrix(A_i, m.b_T)

    @staticmethod
    def _min_norm(A: NDArray[np.float64], w: NDArray[np.float64]) -> NDArray[np.float64]:
        """A^# w = A^T (A A^T)^-1 w, as (8) (A has full row rank): a 6x6 solve, not an SVD."""
        return A.T @ np.linalg.solve(A @ A.T, w)

    def _wrench(self, R_wb: NDArray[np.float64], a_w: NDArray[np.float64]) -> NDArray[np.float64]:
        m = self.model
        return np.concatenate([R_wb.T @ (m.m_b * a_w + m.m_total * m.g * E3), np.zeros(3)])  # (8), at rest

    def _solve(self, R: NDArray[np.float64], w: NDArray[np.float64]) -> NDArray[np.float64]:
        F = None
        for _ in range(2):  # the VAs' offsets d q_i follow the thrusts (a few mm: two passes)
            F = self._min_norm(self._matrix(R, F), w).reshape(3, 3)
        assert F is not None  # the loop ran
        return F

    def thrusts(self, R_wb: ArrayLike, a_w: ArrayLike = (0.0, 0.0, 0.0)) -> NDArray[np.float64]:
        """(3, 3): F_i (body) that (8) asks for at rest at R_wb, accelerating at a_w (world)."""
        R = np.asarray(R_wb, dtype=float)
        return self._solve(R, self._wrench(R, np.asarray(a_w, dtype=float)))

    def check(self, R_wb: ArrayLike, a_w: ArrayLike = (0.0, 0.0, 0.0)) -> Feasibility:
        """A pose held at R_wb, accelerating at a_w (world)."""
        return self._result(self.thrusts(R_wb, a_w))

    def check_force(self, R_wb: ArrayLike, f_b: ArrayLike) -> Feasibility:
        """A body force f_b [N] (the rotors' sum, body frame) at R_wb, no torque: (8) with w = [f_b; 0]."""
        R = np.asarray(R_wb, dtype=float)
        return self._result(self._solve(R, np.concatenate([np.asarray(f_b, dtype=float), np.zeros(3)])))

    def _result(self, F: NDArray[np.float64]) -> Feasibility:
        n = np.linalg.norm(F, axis=1)
        fmax = self.f_max_n
        return Feasibility(float(1.0 - n.max() / fmax), (float(n[0]), float(n[1]), float(n[2])), fmax)

    def max_acceleration(self, R_wb: ArrayLike, d_w: ArrayLike) -> float:
        """The largest s >= 0 with a_w = s d_w attainable at R_wb [m/s^2 along unit d_w]; 0 if even
        a hover is not. F is affine in s for fixed VA offsets; they follow the thrusts, so the
        offsets are re-set at each pass's answer (three passes)."""
        R = np.asarray(R_wb, dtype=float)
        d = np.asarray(d_w, dtype=float)
        d = d / np.linalg.norm(d)
        w0 = self._wrench(R, np.zeros(3))
        w1 = np.concatenate([R.T @ (self.model.m_b * d), np.zeros(3)])
        fmax2 = self.f_max_n ** 2
        F_at = self.thrusts(R)
        s_max = 0.0
        for _ in range(3):
            X = self._min_norm(self._matrix(R, F_at), np.column_stack([w0, w1]))
            F0, F1 = X[:, 0].reshape(3, 3), X[:, 1].reshape(3, 3)
            s_max = math.inf
            for i in range(3):  # |F0 + s F1|^2 = F_max^2
                a, b, c = float(F1[i] @ F1[i]), float(F0[i] @ F1[i]), float(F0[i] @ F0[i]) - fmax2
                if c > 0.0:
                    return 0.0
                if a > 1e-18:
                    s_max = min(s_max, (-b + math.sqrt(b * b - a * c)) / a)
            if not math.isfinite(s_max):
                return s_max
            F_at = F0 + s_max * F1
        return s_max

    def max_acceleration_both_ways(self, R_wb: ArrayLike, d_w: ArrayLike) -> float:
        """min(largest along d_w, largest along -d_w), in one pass with the hover's VA offsets (what
        a move at a modest REF_A_MAX needs; :meth:`max_acceleration` refines the offsets): F0 and F1
        are the same both ways, only the sign of s differs. One 6x6 solve for both, so a setpoint
        check stays cheap on the autopilot's loop thread."""
        R = np.asarray(R_wb, dtype=float)
        d = np.asarray(d_w, dtype=float)
        d = d / np.linalg.norm(d)
        F_h = self.thrusts(R)
        w0 = self._wrench(R, np.zeros(3))
        w1 = np.concatenate([R.T @ (self.model.m_b * d), np.zeros(3)])
        X = self._min_norm(self._matrix(R, F_h), np.column_stack([w0, w1]))
        F0, F1 = X[:, 0].reshape(3, 3), X[:, 1].reshape(3, 3)
        fmax2 = self.f_max_n ** 2
        s_max = math.inf
        for sign in (1.0, -1.0):
            for i in range(3):  # |F0 + s F1|^2 = F_max^2, s along sign * d
                a, b, c = float(F1[i] @ F1[i]), sign * float(F0[i] @ F1[i]), float(F0[i] @ F0[i]) - fmax2
                # the hover itself within ONE_PASS_HOVER_SHARE of the limit: the hover's VA offsets
                # are not to be trusted there (MOT_W_MAX 107 rad/s, a hover at 106: the one pass
                # found 0.8 m/s^2 where the refined offsets leave none), so say none, which sends
                # the caller to the refined value
                if c > -ONE_PASS_HOVER_SHARE * fmax2:
                    return 0.0
                if a > 1e-18:
                    s_max = min(s_max, (-b + math.sqrt(b * b - a * c)) / a)
        return s_max

    def max_accelerations(self, R_wb: ArrayLike) -> NDArray[np.float64]:
        """(6,): the largest acceleration up, down, +x, -x, +y, -y (world) at R_wb [m/s^2]."""
        return np.array([self.max_acceleration(R_wb, d) for d in DIRECTIONS_W])
