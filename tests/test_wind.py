"""plant.wind: the bounded Dryden-shaped fresh breeze (paper-notes "Section V's missing pieces")."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from plant.wind import build_wind_table, wind_series_w, wind_velocity_w
from tricopter_common import jit
from tricopter_common.params import WindParams

pytestmark = pytest.mark.usefixtures("kernels")  # tests/conftest.py
wind_velocity_w = jit.from_python(wind_velocity_w)

KN = 1852.0 / 3600.0  # m/s per knot
T_LONG = np.arange(0.0, 2000.0, 0.01)  # 200 000 samples over 2000 s


@pytest.fixture(scope="module")
def breeze():
    wt = build_wind_table(WindParams())
    return wt, wind_series_w(T_LONG, wt)


def test_same_seed_same_wind_other_seed_other_wind():
    t = np.linspace(0.0, 100.0, 5001)
    a = wind_series_w(t, build_wind_table(WindParams(seed=3)))
    b = wind_series_w(t, build_wind_table(WindParams(seed=3)))
    c = wind_series_w(t, build_wind_table(WindParams(seed=4)))
    np.testing.assert_array_equal(a, b)
    assert np.max(np.abs(a - c)) > 0.2, "a different seed must give a different gust history"
    # the mean wind does not depend on the seed
    np.testing.assert_allclose(a.mean(0), c.mean(0), atol=0.15)


def test_gusts_bounded_per_component(breeze):
    wt, w = breeze
    comp = (w - wt.mean_w) @ wt.axes_w  # along-wind, lateral, vertical
    peak = np.max(np.abs(comp), axis=0)
    bound = np.array([1.0, 0.8, 0.5])
    assert np.all(peak <= bound + 1e-12), f"gust peaks {peak} exceed {bound}"
    # not trivially zero: each component uses a good part of its bound (measured ~0.63, 0.50, 0.35)
    assert np.all(peak > 0.4 * bound), f"gust peaks {peak} are suspiciously small"


def test_amplitudes_add_up_to_the_bound():
    # the bound is tight: |gust_j| <= sum of amplitudes = bound_j
    for bounds in ((1.0, 0.8, 0.5), (2.0, 0.1, 0.0)):
        wt = build_wind_table(WindParams(gust_bound_m_s=bounds))
        np.testing.assert_allclose(wt.amp.sum(axis=1), bounds, rtol=1e-12, atol=1e-15)
        assert np.all(wt.amp >= 0.0)


def test_wind_speed_is_a_fresh_breeze(breeze):
    wt, w = breeze
    sp = np.linalg.norm(w, axis=1)
    assert sp.min() >= 17 * KN, f"min |wind| {sp.min():.3f} m/s below 17 kn"
    assert sp.max() <= 21 * KN, f"max |wind| {sp.max():.3f} m/s above 21 kn"
    assert np.mean(sp) == pytest.approx(19 * KN, abs=0.05)
    np.testing.assert_allclose(w.mean(axis=0), wt.mean_w, atol=0.02)


def test_mean_wind_direction_and_axes():
    h = 1.0
    wt = build_wind_table(WindParams(toward_heading_rad=h, mean_speed_m_s=9.77))
    np.testing.assert_allclose(wt.mean_w, 9.77 * np.array([math.cos(h), math.sin(h), 0.0]), atol=1e-12)
    A = wt.axes_w
    np.testing.assert_allclose(A.T @ A, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(A[:, 2], [0.0, 0.0, 1.0])  # vertical gust along E3
    np.testing.assert_allclose(A[:, 0] * 9.77, wt.mean_w, atol=1e-12)  # along-wind axis
    assert abs(A[2, 1]) < 1e-15  # lateral is horizontal


def test_amplitudes_follow_dryden_spectrum():
    """Band amplitude^2 / omega (log-spaced bands) is proportional to the Dryden PSD."""
    p = WindParams()
    wt = build_wind_table(p)
    om = wt.omega[0]
    assert om[0] == pytest.approx(0.05) and om[-1] == pytest.approx(20.0)
    np.testing.assert_allclose(np.diff(np.log(om)), np.log(400.0) / 23, rtol=1e-12)  # log spaced
    U = 9.77
    for j, L in enumerate((10.0, 5.0, 2.0)):
        x = L * om / U
        psd = 1.0 / (1.0 + x**2) if j == 0 else (1.0 + 3.0 * x**2) / (1.0 + x**2) ** 2
        shape = wt.amp[j] ** 2 / om
        np.testing.assert_allclose(shape / shape[0], psd / psd[0], rtol=1e-10,
                                   err_msg=f"gust component {j} is not Dryden-shaped")
    # along-wind (first-order roll-off above U/L ~ 1 rad/s): amplitude peaks near U / L_u
    k_peak = int(np.argmax(wt.amp[0]))
    assert 0.3 < om[k_peak] < 3.0, f"along-wind amplitude peaks at {om[k_peak]} rad/s"


def test_calm_is_zero():
    wt = build_wind_table(WindParams(kind="calm"))
    t = np.linspace(0.0, 50.0, 1001)
    np.testing.assert_array_equal(wind_series_w(t, wt), 0.0)
    for tk in (0.0, 1.5, 1234.5):
        assert wind_velocity_w(tk, wt) == (0.0, 0.0, 0.0)


def test_zero_gust_bound_is_steady_mean():
    wt = build_wind_table(WindParams(gust_bound_m_s=(0.0, 0.0, 0.0), mean_speed_m_s=5.0))
    w = wind_series_w(np.linspace(0, 100, 101), wt)
    np.testing.assert_allclose(w, np.tile([5.0, 0.0, 0.0], (101, 1)), atol=1e-15)


@settings(max_examples=30, deadline=None)
@given(st.floats(0.0, 5000.0), st.integers(0, 2**31 - 1), st.floats(-math.pi, math.pi))
def test_jit_wind_matches_vectorised(t, seed, heading):
    wt = build_wind_table(WindParams(seed=seed, toward_heading_rad=heading))
    ts = np.array([t, t + 0.37, 2 * t + 1.0])
    ref = wind_series_w(ts, wt)
    for k in range(3):
        np.testing.assert_allclose(wind_velocity_w(float(ts[k]), wt), ref[k], rtol=0, atol=1e-11)
