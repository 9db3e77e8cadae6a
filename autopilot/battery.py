"""The battery as the autopilot sees it: the plant's reading (plant/battery.py, the BATTERY topic)
into a warning level, a time remaining and the rotors' top speed. Pure: readings in, levels out.

As PX4's battery library (src/lib/battery): the warning follows the remaining fraction against
BAT_LOW_THR, BAT_CRIT_THR and BAT_EMERGEN_THR and, armed, only rises (a sagging voltage that
recovers at rest does not clear a warning in flight); disarmed it follows the reading. The time
remaining is the charge left over the average current (a first-order filter of the current,
BAT_CURRENT_TAU_S), once the current is a load (> 0.1 A). What the warning makes the vehicle do is
the failsafe table's (autopilot/failsafe.py BATTERY_ACT), never the truth: only what the reading says.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from autopilot.params import ParamStore
from tricopter_common.messages import BatteryWarning

BAT_CURRENT_TAU_S = 20.0  # the average current's filter (time remaining)
MIN_LOAD_A = 0.1
V_CELL_FULL = 4.2  # a charged LiPo cell [V]: the top speed's reference (the plant's pack model too)
STALE_S = 2.0  # simulated seconds without a reading: the battery is unknown (NaN), not empty


@dataclass(frozen=True)
class BatteryReading:
    """One reading: voltage [V], current [A], consumed [mAh], remaining [0, 1], capacity [mAh], cells."""

    voltage_v: float
    current_a: float
    consumed_mah: float
    remaining: float
    capacity_mah: float
    cells: int


class BatteryMonitor:
    """The latest reading, its warning level and the time remaining."""

    def __init__(self, params: ParamStore) -> None:
        self.p = params
        self.reading: BatteryReading | None = None
        self.t_s = -math.inf  # when the reading was made (simulated)
        self.warning = BatteryWarning.NONE
        self.current_avg_a = math.nan

    def level(self, remaining: float) -> BatteryWarning:
        """PX4's determineWarning: the level of a remaining fraction."""
        p = self.p
        if remaining < p["BAT_EMERGEN_THR"]:
            return BatteryWarning.EMERGENCY
        if remaining < p["BAT_CRIT_THR"]:
            return BatteryWarning.CRITICAL
        if remaining < p["BAT_LOW_THR"]:
            return BatteryWarning.LOW
        return BatteryWarning.NONE

    def update(self, t_s: float, r: BatteryReading, armed: bool) -> BatteryWarning | None:
        """Take a reading made at simulated time t_s: the new warning level if it rose now, else None."""
        dt = t_s - self.t_s
        if math.isfinite(dt) and dt > 0.0 and math.isfinite(self.current_avg_a):
            a = 1.0 - math.exp(-dt / BAT_CURRENT_TAU_S)
            self.current_avg_a += a * (r.current_a - self.current_avg_a)
        else:
            self.current_avg_a = r.current_a
        self.reading, self.t_s = r, t_s
        new = self.level(r.remaining)
        if not armed:
            self.warning = new  # on the ground, disarmed, it follows the reading (a fresh pack clears it)
            return None
        if new > self.warning:
            self.warning = new
            return new
        return None

    def fresh(self, t_s: float) -> bool:
        return self.reading is not None and t_s - self.t_s <= STALE_S

    def time_remaining_s(self) -> float:
        """The charge left over the average current [s] (NaN: no reading, or no load)."""
        r = self.reading
        if r is None or not self.current_avg_a > MIN_LOAD_A:
            return math.nan
        return max(r.remaining, 0.0) * r.capacity_mah * 3.6 / self.current_avg_a

    def top_speed_scale(self, t_s: float) -> float:
        """The rotors' top speed against a charged pack's (a motor's no-load speed is Kv V): the
        loaded voltage over the cells' charged voltage, at most 1 (1 without a fresh reading)."""
        r = self.reading
        if r is None or not self.fresh(t_s) or r.cells <= 0:
            return 1.0
        return min(max(r.voltage_v / (V_CELL_FULL * r.cells), 0.0), 1.0)

    def arming_refusal(self, t_s: float) -> str:
        """Why arming is refused (PX4's battery pre-arm check), or ''."""
        r = self.reading
        if r is None:
            return ""  # an ideal pack (no battery model): nothing to check
        if not self.fresh(t_s):
            return f"no battery reading for {t_s - self.t_s:.1f} s"
        if r.remaining < self.p["BAT_LOW_THR"]:
            return f"battery low: {100 * r.remaining:.0f} % (BAT_LOW_THR {100 * self.p['BAT_LOW_THR']:.0f} %)"
        return ""
