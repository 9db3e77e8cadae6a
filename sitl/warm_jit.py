"""Fill the numba JIT cache (`python -m sitl.warm_jit`), e.g. once when a container image is built.

Every kernel (tricopter_common/jit.py) is cached (NUMBA_CACHE_DIR, else __pycache__ next to the
sources): the first process that loads one compiles it, later ones load it in well under a
second. This loads every kernel of the plant and the autopilot, then flies the autopilot's core
against the plant's stepping core for a few seconds (ground idle, arm, takeoff, an offboard pose
rolled 90 deg, land) as a check that they work. With NUMBA_DEBUG_CACHE=1 a process prints
"[cache] data saved" for anything it had to compile; after this, a SITL flight should print
none (the container CI checks that).
"""

from __future__ import annotations

import math
import sys
import time


def fly() -> dict[str, float]:
    """A short flight of the autopilot core against the plant core; returns what it reached."""
    from autopilot.core import Autopilot
    from autopilot.params import ParamStore
    from plant.fleet import PlantSim
    from plant.process import rest_height
    from plant.state import make_state
    from tricopter_common import messages as msg
    from tricopter_common import so3
    from tricopter_common.layout import STATE
    from tricopter_common.messages import Command, FlightMode, SetpointMask
    from tricopter_common.params import GroundContact, sitl_plant, sitl_vehicle

    cfg = sitl_plant()
    contact = GroundContact()
    sim = PlantSim(cfg, make_state(x=(0.0, 0.0, rest_height(cfg.contact))), 1000.0)
    ap = Autopilot(sitl_vehicle(), ParamStore(None), 1000.0, contact.rest_height_m)
    out: dict[str, float] = {}

    def run(seconds: float, until=None, each=None) -> None:
        for k in range(int(seconds * 1000)):
            if each is not None and k % 50 == 0:  # 20 Hz, like an offboard client
                each()
            sim.step(ap.on_state(sim.t, sim.y).copy())
            if until is not None and until():
                return

    def cmd(c: Command, *p: float) -> None:
        r, text, _ = ap.command(int(c), tuple(p) + (math.nan,) * (7 - len(p)), "")
        if int(r) != 0:
            raise RuntimeError(f"warm-up flight: {c.name} refused: {text}")

    run(0.5)
    cmd(Command.ARM, 0.0)
    cmd(Command.TAKEOFF, 1.5)
    run(10.0, until=lambda: ap.fm.mode == FlightMode.HOLD)
    out["takeoff_height_m"] = float(sim.y[STATE.X][2])
    x = sim.y[STATE.X].copy()
    q_roll = so3.rot_to_quat(so3.quat_to_rot(sim.y[STATE.Q]) @ so3.rot_x(math.pi / 2))

    def setpoint() -> None:
        ap.fm.setpoint(msg.setpoint(SetpointMask.POSITION | SetpointMask.ATTITUDE, x_w=x, q_wb=q_roll), sim.t, sim.y)

    run(1.2, each=setpoint)
    cmd(Command.SET_MODE, float(FlightMode.OFFBOARD))
    run(4.0, each=setpoint)
    R = so3.quat_to_rot(sim.y[STATE.Q])
    out["roll_deg"] = math.degrees(math.atan2(R[2, 1], R[2, 2]))
    cmd(Command.LAND)
    run(20.0, until=lambda: not ap.fm.armed)
    out["landed_armed"] = float(ap.fm.armed)
    return out


def main() -> int:
    from autopilot.kernels import ALL, ESTIMATOR_OUTDOOR
    from plant.kernels import PLANT, SENSORS_OUTDOOR
    from tricopter_common import jit

    t0 = time.perf_counter()
    p = jit.load(PLANT + SENSORS_OUTDOOR + ALL + ESTIMATOR_OUTDOOR)  # the sensors and the estimator, both profiles
    t1 = time.perf_counter()
    reached = fly()
    t2 = time.perf_counter()
    print(f"warm_jit: {p.total} kernels ({p.compiled} compiled) in {t1 - t0:.1f} s, flight {t2 - t1:.1f} s; "
          + ", ".join(f"{k} {v:.2f}" for k, v in reached.items()), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
