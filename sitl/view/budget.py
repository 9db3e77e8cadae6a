"""The live view's CPU budget: how much its frame periods stretch so that it does not slow the simulation.

A frame's cost grows with the fleet (the frame trees, the scene and the plots are built per vehicle),
and on a machine whose cores the simulation keeps busy every cycle the view takes is one the plant and
the autopilot do not get, nice or not. So, once a window (1 s), :class:`FrameBudget` compares the
view's own CPU (all its threads) with the machine's idle time:

- the machine has idle cores to spare, more than the view would add by relaxing: the periods relax
  back towards the nominal ones (30 Hz scene, 50 Hz plots);
- it has none and the view takes more than its budget (``cpu_cores`` of one core): the periods
  stretch by the ratio, damped (a square root: a frame's cost is not all proportional to its rate,
  the Zenoh receive threads' is not), up to ``max_stretch``;
- else they hold.

On an idle machine the view runs at its nominal rates whatever it costs; on a busy one at the rate its
budget buys. Pure: the wall clock, the view's CPU time and the machine's idle time come in as numbers
(:func:`read_idle_s` is the one reader of ``/proc/stat``; None where there is none: then the machine is
taken as busy, and the budget always holds).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

DEFAULT_CPU_CORES = 0.08  # the view's share of one core on a busy machine (its 5 % goal: 10 % of 2 cores)
WINDOW_S = 1.0
MAX_STRETCH = 10.0  # the scene at 3 Hz, the plots at 5 Hz at most busy
IDLE_MARGIN_CORES = 0.25  # idle the machine keeps after the view relaxes, before it may relax
RELAX = 1.5  # the periods' step back towards the nominal ones


@dataclass
class FrameBudget:
    """The frame periods' stretch factor (>= 1), updated once a window from the view's CPU and the
    machine's idle time (both cumulative seconds, read by the caller)."""

    cpu_cores: float = DEFAULT_CPU_CORES
    window_s: float = WINDOW_S
    max_stretch: float = MAX_STRETCH
    stretch: float = 1.0
    _t0: float | None = None
    _cpu0: float = 0.0
    _idle0: float | None = None
    last_cpu_cores: float = math.nan  # the view's CPU over the last window [cores]
    last_idle_cores: float | None = None  # the machine's idle over the last window [cores], None: unknown

    def __post_init__(self) -> None:
        if not (self.cpu_cores > 0.0 and math.isfinite(self.cpu_cores)):
            raise ValueError(f"cpu_cores {self.cpu_cores}: must be a positive number of cores")
        if not self.max_stretch >= 1.0:
            raise ValueError(f"max_stretch {self.max_stretch}: must be at least 1")

    def update(self, wall_s: float, cpu_s: float, idle_s: float | None) -> float:
        """The stretch after this sample (wall clock [s], the view's CPU time [s], the machine's idle
        time [s] summed over its cores, or None); it changes only at the end of a window."""
        if self._t0 is None:
            self._t0, self._cpu0, self._idle0 = wall_s, cpu_s, idle_s
            return self.stretch
        dt = wall_s - self._t0
        if dt < self.window_s:
            return self.stretch
        used = max(0.0, cpu_s - self._cpu0) / dt
        idle = None if idle_s is None or self._idle0 is None else max(0.0, idle_s - self._idle0) / dt
        self._t0, self._cpu0, self._idle0 = wall_s, cpu_s, idle_s
        self.last_cpu_cores, self.last_idle_cores = used, idle
        # relaxing by RELAX would add about used * (RELAX - 1) cores: only if the machine has them idle
        if idle is not None and idle > IDLE_MARGIN_CORES + used * (RELAX - 1.0):
            self.stretch = max(1.0, self.stretch / RELAX)
        elif used > self.cpu_cores and (idle is None or idle < IDLE_MARGIN_CORES):
            self.stretch = min(self.max_stretch, self.stretch * math.sqrt(used / self.cpu_cores))
        return self.stretch


def read_idle_s() -> float | None:
    """The machine's idle time [s] since boot, summed over its cores (``/proc/stat``: idle + iowait),
    None where it cannot be read."""
    try:
        with open("/proc/stat", encoding="ascii") as f:
            fields = f.readline().split()
        return (int(fields[4]) + int(fields[5])) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return None
