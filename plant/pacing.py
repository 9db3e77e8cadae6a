"""The plant's timing: when a period waits for its command, how long, and what it steps with. Pure.

Four modes (msg.PlantMode), each period one event, a table of (mode, event) -> (mode, what is applied,
what to say); no clock (the wall times come in as numbers), no transport.

- **Lockstep** (--speed 0): period k waits up to --grace (wall) for the command answering state k, and
  steps with it: a run is deterministic and as fast as the processes allow. None within the grace:
  **free run**: time runs on at real time with the rotors stopped (gimbals hold, propellers braked,
  as servos and ESCs do on signal loss), each period looking once for a command for its state, and
  lockstep resumes with the first that answers.
- **Paced** (--speed F): time advances at F x wall clock. Period k waits for its own command until its
  deadline (absolute: ``wall0 + (k + 1) dt / F``) and up to --catch-up past it, then steps at the
  deadline (lockstep at real time, as PX4 SITL does). A late command is still applied to its own
  period, and the next periods catch up; only one later than the catch-up is replaced by the previous
  command (held). The catch-up wait applies after a miss too: at a speed the machine cannot reach
  (--speed 10 on 2 vCPUs) every deadline is in the past, and not waiting then starved the autopilot of
  its own states until the rotors stopped (seen at 1.9x). With no command for --actuator-timeout
  seconds of *simulated* time: **actuator timeout**, the rotors stopped, no catch-up wait (the
  autopilot is gone), until a command comes back.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum, IntEnum
from typing import NamedTuple

from tricopter_common.messages import PlantMode


class Event(IntEnum):
    """What the wait for a period's command ended with (an IntEnum: the table's key is hashed each period,
    and a plain Enum hashes in Python)."""

    COMMAND = 0  # the command answering this period's state came
    LATE = 1  # none (paced: within the actuator timeout)
    TIMED_OUT = 2  # none, and none for longer than the actuator timeout (simulated)


class Apply(Enum):
    """What the period steps with."""

    COMMAND = "command"  # the command that came
    HELD = "held"  # the previous command
    STOPPED = "stopped"  # every rotor stopped
    NOTHING = "nothing"  # no step: the period is published again (lockstep lost, free run begins)


class Note(Enum):
    """A change the plant logs and announces in its status."""

    ACTUATOR_TIMEOUT = "actuator timeout: rotors stopped"
    COMMANDS_BACK = "actuator commands back"
    LOCKSTEP_LOST = "lockstep lost: free-running, rotors stopped"
    LOCKSTEP_RESUMED = "lockstep resumed"


# (mode, event) -> (next mode, what is applied, what is said). Lockstep and free run do not tell a
# late command from a timed-out one (each is "none").
TRANSITIONS: dict[tuple[PlantMode, Event], tuple[PlantMode, Apply, Note | None]] = {
    (PlantMode.PACED, Event.COMMAND): (PlantMode.PACED, Apply.COMMAND, None),
    (PlantMode.PACED, Event.LATE): (PlantMode.PACED, Apply.HELD, None),
    (PlantMode.PACED, Event.TIMED_OUT): (PlantMode.ACTUATOR_TIMEOUT, Apply.STOPPED, Note.ACTUATOR_TIMEOUT),
    (PlantMode.ACTUATOR_TIMEOUT, Event.COMMAND): (PlantMode.PACED, Apply.COMMAND, Note.COMMANDS_BACK),
    (PlantMode.ACTUATOR_TIMEOUT, Event.LATE): (PlantMode.ACTUATOR_TIMEOUT, Apply.STOPPED, None),
    (PlantMode.ACTUATOR_TIMEOUT, Event.TIMED_OUT): (PlantMode.ACTUATOR_TIMEOUT, Apply.STOPPED, None),
    (PlantMode.LOCKSTEP, Event.COMMAND): (PlantMode.LOCKSTEP, Apply.COMMAND, None),
    (PlantMode.LOCKSTEP, Event.LATE): (PlantMode.FREE_RUN, Apply.NOTHING, Note.LOCKSTEP_LOST),
    (PlantMode.LOCKSTEP, Event.TIMED_OUT): (PlantMode.FREE_RUN, Apply.NOTHING, Note.LOCKSTEP_LOST),
    (PlantMode.FREE_RUN, Event.COMMAND): (PlantMode.LOCKSTEP, Apply.COMMAND, Note.LOCKSTEP_RESUMED),
    (PlantMode.FREE_RUN, Event.LATE): (PlantMode.FREE_RUN, Apply.STOPPED, None),
    (PlantMode.FREE_RUN, Event.TIMED_OUT): (PlantMode.FREE_RUN, Apply.STOPPED, None),
}


@dataclass(frozen=True)
class PacingConfig:
    """The plant's timing options [s]: --speed (0: lockstep), --grace, --catch-up, --actuator-timeout."""

    dt_s: float  # the control period (simulated)
    speed: float = 0.0
    grace_s: float = 0.5
    catch_up_s: float = 0.02
    actuator_timeout_s: float = 0.1

    def __post_init__(self) -> None:
        for name in ("dt_s", "grace_s", "actuator_timeout_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be finite and > 0, got {v}")
        for name in ("speed", "catch_up_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {v}")


class Wait(NamedTuple):  # a NamedTuple, not a dataclass: one is made each 1 kHz period
    """How a period takes its command: sleep until ``sleep_until_s`` (wall; None: not), then wait up to
    ``wait_s`` (wall) for it."""

    sleep_until_s: float | None
    wait_s: float


class Decision(NamedTuple):  # as Wait
    """What a period does once its wait is over: step with ``apply`` at ``step_at_s`` (wall; None: at
    once), and ``note`` what changed (None: nothing)."""

    mode: PlantMode
    apply: Apply
    step_at_s: float | None
    note: Note | None


class Pacer:
    """The timing of one plant's periods: :meth:`wait` before each period's command, :meth:`decide`
    after it. Wall times [s] are the caller's clock (time.perf_counter in the plant), from ``wall0_s``,
    the moment time started."""

    def __init__(self, cfg: PacingConfig, wall0_s: float) -> None:
        self.cfg = cfg
        self.wall0_s = wall0_s
        self.mode = PlantMode.PACED if cfg.speed > 0 else PlantMode.LOCKSTEP
        self.last_command_t_s = 0.0  # simulated; the actuator timeout counts from the start
        self._free0_s = 0.0  # free run: the wall time of simulated time 0 (real time from the loss)
        self.timeouts = 0  # lockstep losses and actuator timeouts
        self.paced = cfg.speed > 0

    def deadline_s(self, k: int) -> float:
        """Paced: the wall time period k ends (absolute: late periods catch up)."""
        return self.wall0_s + (k + 1) * self.cfg.dt_s / self.cfg.speed

    def wait(self, k: int, t_s: float, now_s: float) -> Wait:
        """How period k (at simulated time t_s) waits for its command, at wall time now_s."""
        if self.paced:
            grace = self.cfg.catch_up_s if self.mode != PlantMode.ACTUATOR_TIMEOUT else 0.0
            return Wait(None, max(0.0, self.deadline_s(k) - now_s) + grace)
        if self.mode == PlantMode.LOCKSTEP:
            return Wait(None, self.cfg.grace_s)
        return Wait(self._free0_s + t_s + self.cfg.dt_s, 0.0)  # free run: at real time, a look for one

    def decide(self, k: int, t_s: float, got_command: bool, now_s: float) -> Decision:
        """Period k's step, its wait over (``got_command``: the command answering it came), at now_s."""
        if got_command:
            event = Event.COMMAND
            self.last_command_t_s = t_s
        elif self.paced and t_s - self.last_command_t_s > self.cfg.actuator_timeout_s:
            event = Event.TIMED_OUT
        else:
            event = Event.LATE
        mode, apply, note = TRANSITIONS[(self.mode, event)]
        if note in (Note.ACTUATOR_TIMEOUT, Note.LOCKSTEP_LOST):
            self.timeouts += 1
        if note == Note.LOCKSTEP_LOST:
            self._free0_s = now_s - t_s
        self.mode = mode
        return Decision(mode, apply, self.deadline_s(k) if self.paced else None, note)
