"""The live view's CPU budget (sitl/view/budget.py): a fake clock, a fake CPU meter and a fake machine."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sitl.view import budget as vb


class FakeMachine:
    """The view costs ``base + per_frame / stretch`` cores (its frames at the stretched rate, the Zenoh
    receive threads' fixed part), the simulation ``sim`` cores of ``cores``: what is left is idle."""

    def __init__(self, cores: float, sim: float, base: float, per_frame: float) -> None:
        self.cores, self.sim, self.base, self.per_frame = cores, sim, base, per_frame
        self.t = self.cpu = self.idle = 0.0

    def view_cores(self, stretch: float) -> float:
        return self.base + self.per_frame / stretch

    def run(self, b: vb.FrameBudget, windows: int, dt: float = 0.25) -> list[float]:
        out = []
        b.update(self.t, self.cpu, self.idle)
        for _ in range(int(windows * b.window_s / dt)):
            used = self.view_cores(b.stretch)
            self.t += dt
            self.cpu += used * dt
            self.idle += max(0.0, self.cores - self.sim - used) * dt
            out.append(b.update(self.t, self.cpu, self.idle))
        return out


def test_an_idle_machine_keeps_the_nominal_rates_whatever_the_view_costs() -> None:
    m = FakeMachine(cores=2.0, sim=0.6, base=0.03, per_frame=0.5)  # the view at 0.53 cores: 0.87 idle
    b = vb.FrameBudget()
    assert set(m.run(b, 20)) == {1.0}


def test_a_busy_machine_brings_the_view_within_its_budget() -> None:
    """No idle core (the simulation takes what the view leaves): the stretch grows until the view is
    within its budget, damped, and then holds (no oscillation)."""
    m = FakeMachine(cores=2.0, sim=2.0, base=0.03, per_frame=0.17)  # a fleet of 10 at 30 Hz
    b = vb.FrameBudget(cpu_cores=0.08)
    s = m.run(b, 30)
    assert s[0] == 1.0 and s[-1] > 3.0
    assert m.view_cores(s[-1]) <= 0.08 * 1.02  # approached from above (the damping)
    assert all(b2 >= a for a, b2 in zip(s, s[1:], strict=False))  # monotone on the way: no oscillation
    assert s[-1] / s[-16] < 1.01  # settled: the last four windows within 1 %


def test_the_stretch_relaxes_when_the_load_goes_and_is_bounded() -> None:
    m = FakeMachine(cores=2.0, sim=2.0, base=0.2, per_frame=1.0)  # the budget cannot be met: the bound
    b = vb.FrameBudget(cpu_cores=0.08, max_stretch=6.0)
    assert m.run(b, 40)[-1] == 6.0
    m.sim = 0.0  # the fleet stopped: cores idle (more than the view at its nominal rates takes)
    s = m.run(b, 10)
    assert s[-1] == 1.0 and min(s) >= 1.0


def test_without_the_machines_idle_time_the_budget_always_holds() -> None:
    b = vb.FrameBudget(cpu_cores=0.1)
    b.update(0.0, 0.0, None)
    assert b.update(0.5, 0.2, None) == 1.0  # within the window: unchanged
    s = b.update(1.0, 0.4, None)  # 0.4 cores of a 0.1 budget
    assert s == pytest.approx(2.0) and b.last_cpu_cores == pytest.approx(0.4) and b.last_idle_cores is None


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.floats(0.0, 3.0), st.floats(0.0, 4.0), st.one_of(st.none(), st.floats(0.0, 8.0))),
                min_size=1, max_size=40))
def test_the_stretch_stays_within_its_bounds(samples) -> None:
    """Whatever the meters say (clocks that stall, CPU or idle that go back), the stretch is finite and
    in [1, max_stretch]."""
    b = vb.FrameBudget(max_stretch=7.0)
    t = cpu = idle = 0.0
    for dt, dcpu, didle in samples:
        t, cpu = t + dt, cpu + dcpu - 0.5
        idle += 0.0 if didle is None else didle - 1.0
        s = b.update(t, cpu, None if didle is None else idle)
        assert math.isfinite(s) and 1.0 <= s <= 7.0


@pytest.mark.parametrize("kw", [{"cpu_cores": 0.0}, {"cpu_cores": math.nan}, {"cpu_cores": -1.0},
                                {"max_stretch": 0.5}])
def test_bad_budgets_are_refused(kw) -> None:
    with pytest.raises(ValueError):
        vb.FrameBudget(**kw)


def test_the_machines_idle_time_reads_and_advances() -> None:
    a = vb.read_idle_s()
    if a is None:
        pytest.skip("no /proc/stat here")
    assert a > 0.0 and vb.read_idle_s() >= a
