"""The plant's timing (plant/pacing.py) on a fake clock: its four modes, and the bugs it once had."""

from __future__ import annotations

import itertools

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from plant.pacing import TRANSITIONS, Apply, Event, Note, Pacer, PacingConfig
from tricopter_common.messages import PlantMode

DT = 0.001
TIMED = (PlantMode.LOCKSTEP, PlantMode.PACED, PlantMode.FREE_RUN, PlantMode.ACTUATOR_TIMEOUT)


def test_the_table_has_a_row_for_every_mode_and_event() -> None:
    assert set(TRANSITIONS) == set(itertools.product(TIMED, Event))
    for (mode, _), (nxt, _, _) in TRANSITIONS.items():
        paced = mode in (PlantMode.PACED, PlantMode.ACTUATOR_TIMEOUT)
        assert (nxt in (PlantMode.PACED, PlantMode.ACTUATOR_TIMEOUT)) == paced  # --speed fixes the family


def test_lockstep_waits_the_grace_and_steps_with_each_command() -> None:
    p = Pacer(PacingConfig(DT, speed=0.0, grace_s=0.5), wall0_s=100.0)
    assert p.mode == PlantMode.LOCKSTEP
    for k in range(3):
        w = p.wait(k, k * DT, 100.0 + k)
        assert w.sleep_until_s is None and w.wait_s == 0.5
        d = p.decide(k, k * DT, True, 100.0 + k)
        assert (d.mode, d.apply, d.step_at_s, d.note) == (PlantMode.LOCKSTEP, Apply.COMMAND, None, None)


def test_a_lost_lockstep_free_runs_at_real_time_and_resumes() -> None:
    """No command within the grace: no step (the period is published again), then real time from the
    loss with the rotors stopped, each period looking once; the first command resumes lockstep."""
    p = Pacer(PacingConfig(DT, speed=0.0, grace_s=0.5), wall0_s=0.0)
    t = 2.0  # simulated
    d = p.decide(2000, t, False, now_s=7.0)
    assert (d.mode, d.apply, d.note) == (PlantMode.FREE_RUN, Apply.NOTHING, Note.LOCKSTEP_LOST)
    assert p.timeouts == 1
    for j in range(3):  # period 2000 + j at t + j dt: sleep until 7 s + (j + 1) dt of wall, look, stop
        w = p.wait(2000 + j, t + j * DT, now_s=7.0)
        assert w.sleep_until_s == pytest.approx(7.0 + (j + 1) * DT) and w.wait_s == 0.0
        d = p.decide(2000 + j, t + j * DT, False, now_s=7.0 + (j + 1) * DT)
        assert (d.mode, d.apply, d.note) == (PlantMode.FREE_RUN, Apply.STOPPED, None)
    d = p.decide(2003, t + 3 * DT, True, now_s=7.004)
    assert (d.mode, d.apply, d.note) == (PlantMode.LOCKSTEP, Apply.COMMAND, Note.LOCKSTEP_RESUMED)
    assert p.wait(2004, t + 4 * DT, 7.004).wait_s == 0.5 and p.timeouts == 1


def test_paced_deadlines_are_absolute_and_a_late_command_keeps_its_period() -> None:
    """Period k ends at wall0 + (k + 1) dt / speed whatever came before: a command late within the
    catch-up is applied to its own period and the next periods catch up (waits shrink)."""
    p = Pacer(PacingConfig(DT, speed=0.5, catch_up_s=0.02), wall0_s=10.0)
    assert p.mode == PlantMode.PACED and p.deadline_s(0) == pytest.approx(10.002)
    w = p.wait(0, 0.0, now_s=10.0)
    assert w.sleep_until_s is None and w.wait_s == pytest.approx(0.002 + 0.02)
    d = p.decide(0, 0.0, True, now_s=10.015)  # 13 ms late, within the catch-up
    assert (d.apply, d.step_at_s) == (Apply.COMMAND, pytest.approx(10.002))
    assert p.wait(1, DT, now_s=10.015).wait_s == pytest.approx(0.02)  # its deadline 10.004 is past: catch-up only
    assert p.wait(9, 9 * DT, now_s=10.015).wait_s == pytest.approx(10.020 - 10.015 + 0.02)


def test_paced_past_its_machine_still_waits_the_catch_up() -> None:
    """A speed the machine cannot reach keeps every deadline in the past; not waiting then starved the
    autopilot of its own states until the rotors stopped (seen at --speed 1.9 on 2 vCPUs)."""
    p = Pacer(PacingConfig(DT, speed=10.0, catch_up_s=0.02), wall0_s=0.0)
    for k in range(100, 105):
        assert p.wait(k, k * DT, now_s=5.0).wait_s == pytest.approx(0.02)  # deadlines ~0.01 s, now 5 s
        assert p.decide(k, k * DT, True, now_s=5.0).apply == Apply.COMMAND


def test_the_actuator_timeout_counts_simulated_time_not_wall() -> None:
    """Held commands until --actuator-timeout of simulated time without one, however long the wall
    waits took (at --speed 0.3 each period waits 3.3x its simulated length); then the rotors stop,
    with no catch-up wait, until a command comes back."""
    cfg = PacingConfig(DT, speed=0.3, catch_up_s=0.02, actuator_timeout_s=0.1)
    p = Pacer(cfg, wall0_s=0.0)
    assert p.decide(0, 0.0, True, now_s=0.0).apply == Apply.COMMAND
    for k in range(1, 101):  # t = 0.001 ... 0.100: within the timeout (strictly more is a timeout)
        d = p.decide(k, k * DT, False, now_s=p.deadline_s(k) + 0.02)
        assert (d.mode, d.apply, d.note) == (PlantMode.PACED, Apply.HELD, None), k
    d = p.decide(101, 101 * DT, False, now_s=p.deadline_s(101) + 0.02)
    assert (d.mode, d.apply, d.note) == (PlantMode.ACTUATOR_TIMEOUT, Apply.STOPPED, Note.ACTUATOR_TIMEOUT)
    assert p.timeouts == 1 and d.step_at_s == pytest.approx(p.deadline_s(101))
    w = p.wait(102, 102 * DT, now_s=0.0)
    assert w.wait_s == pytest.approx(p.deadline_s(102))  # to its deadline, no catch-up past it
    assert p.decide(102, 102 * DT, False, now_s=1.0).note is None  # said once
    d = p.decide(103, 103 * DT, True, now_s=1.0)
    assert (d.mode, d.apply, d.note) == (PlantMode.PACED, Apply.COMMAND, Note.COMMANDS_BACK)
    assert p.wait(104, 104 * DT, now_s=p.deadline_s(104)).wait_s == pytest.approx(0.02)


@pytest.mark.parametrize("kw", [{"dt_s": 0.0}, {"dt_s": DT, "speed": -1.0}, {"dt_s": DT, "grace_s": float("nan")},
                                {"dt_s": DT, "catch_up_s": -0.1}, {"dt_s": DT, "actuator_timeout_s": float("inf")}])
def test_bad_timing_options_are_refused(kw) -> None:
    with pytest.raises(ValueError):
        PacingConfig(**kw)


@settings(max_examples=200, deadline=None)
@given(st.one_of(st.just(0.0), st.floats(0.05, 4.0)),
       st.lists(st.tuples(st.booleans(), st.floats(0.0, 0.05)), min_size=1, max_size=300))
def test_any_command_pattern_keeps_the_modes_in_their_family(speed, pattern) -> None:
    """Whatever comes and when: the waits are finite and not negative, a paced plant never leaves the
    paced modes, a stopped or nothing step only without a command, and each loss counted once."""
    p = Pacer(PacingConfig(DT, speed=speed), wall0_s=0.0)
    now, t, k, losses = 0.0, 0.0, 0, 0
    for got, dt_wall in pattern:
        w = p.wait(k, t, now)
        assert 0.0 <= w.wait_s < 1e6 and (w.sleep_until_s is None or w.sleep_until_s >= 0.0)
        now += dt_wall
        d = p.decide(k, t, got, now)
        assert (d.mode in (PlantMode.PACED, PlantMode.ACTUATOR_TIMEOUT)) == (speed > 0)
        assert got == (d.apply == Apply.COMMAND)
        losses += d.note in (Note.LOCKSTEP_LOST, Note.ACTUATOR_TIMEOUT)
        if d.apply != Apply.NOTHING:
            k, t = k + 1, t + DT
    assert p.timeouts == losses
