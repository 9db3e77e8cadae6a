"""The Kalman measurement update (autopilot/kalman.py) against the textbook formulas in numpy."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from autopilot import kalman
from tricopter_common import jit

jit.load(("autopilot.kalman",))
update = jit.from_python(kalman.update)
M_MAX = 6


def _problem(seed: int, n: int, m: int):
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(n, n))
    P = A @ A.T / n + 1e-3 * np.eye(n)
    H = np.zeros((M_MAX, n))
    H[:m] = rng.normal(size=(m, n))
    res = np.zeros(M_MAX)
    res[:m] = rng.normal(size=m)
    rvar = np.zeros(M_MAX)
    rvar[:m] = rng.uniform(0.01, 1.0, size=m)
    return P, H, res, rvar


def _run(P, H, res, rvar, m, gate):
    n = P.shape[0]
    P = P.copy()
    dx = np.full(n, np.nan)
    scratch = np.zeros((n, M_MAX)), np.zeros((M_MAX, M_MAX)), np.zeros((n, M_MAX))
    chi2 = update(P, H, res, rvar, m, gate, scratch[0], scratch[1], scratch[2], dx)
    return chi2, P, dx


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(6, 25), m=st.integers(1, M_MAX))
def test_the_update_is_the_textbook_one(seed, n, m):
    P0, H, res, rvar = _problem(seed, n, m)
    chi2, P, dx = _run(P0, H, res, rvar, m, math.inf)
    Hm, r = H[:m], res[:m]
    S = Hm @ P0 @ Hm.T + np.diag(rvar[:m])
    K = P0 @ Hm.T @ np.linalg.inv(S)
    assert chi2 == pytest.approx(float(r @ np.linalg.solve(S, r)), rel=1e-9)
    np.testing.assert_allclose(dx, K @ r, rtol=1e-8, atol=1e-12)
    np.testing.assert_allclose(P, P0 - K @ Hm @ P0, rtol=1e-8, atol=1e-12)
    assert np.array_equal(P, P.T)  # symmetrised exactly


def test_beyond_the_gate_nothing_changes():
    P0, H, res, rvar = _problem(1, 25, 6)
    res *= 100.0
    chi2, P, dx = _run(P0, H, res, rvar, 6, 22.46)
    assert chi2 > 22.46 and np.array_equal(P, P0) and np.all(np.isnan(dx))  # dx not written


def test_a_nan_innovation_is_rejected_and_p_kept():
    P0, H, res, rvar = _problem(2, 25, 3)
    res[1] = math.nan
    chi2, P, _ = _run(P0, H, res, rvar, 3, 22.46)
    assert math.isnan(chi2) and np.array_equal(P, P0)


def test_a_covariance_that_is_not_positive_gives_inf():
    P0, H, res, rvar = _problem(3, 8, 2)
    P0 = -P0  # S = H P H^T + R negative definite for these rows
    rvar[:2] = 1e-6
    chi2, P, _ = _run(P0, H, res, rvar, 2, 22.46)
    assert chi2 == math.inf and np.array_equal(P, P0)
