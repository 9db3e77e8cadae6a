"""`tricopter-plant`: the physics process of a fleet of vehicles (one by default). It owns simulated time.

Each control period it publishes the states of all its vehicles in one message (stamped with the
simulated time in ns and the period number as sequence) and applies the autopilot's one message of
commands answering it (plant/fleet.py steps them). With --sensors indoor it publishes the
vehicles' sensor readings instead (plant/sensor_models.py, topic SENSORS), and the truth only on
TELEMETRY, which the autopilot does not read. Each vehicle's telemetry and plant status go to
its own keys. A vehicle the autopilot has no command for (its state was refused) has its rotors
stopped; the others fly on.

Timing (plant/pacing.py): lockstep by default (period k advances only when the command for state k has
arrived, so a run is deterministic and as fast as the processes allow; without one within --grace,
time runs on at real time with the rotors stopped), or paced at --speed F x wall clock (each period
waits for its own command until its deadline and --catch-up past it, as PX4 SITL's lockstep at real
time; with no command for --actuator-timeout simulated seconds the rotors stop). The periods
themselves are plant/node.py's; this module parses, builds the configuration and wires them.
"""

from __future__ import annotations

import argparse
import math
import sys
import time

import numpy as np
from numpy.typing import NDArray

from plant.integrator import steps_per_period
from plant.kernels import PLANT, sensor_kernels
from plant.node import NodeOptions, PlantNode
from plant.pacing import PacingConfig
from plant.state import make_state, paper_initial_state
from tricopter_common import jit, topics
from tricopter_common import messages as msg
from tricopter_common.params import (
    GroundContact,
    HomePosition,
    ParameterError,
    PlantConfig,
    SensorNoise,
    WindParams,
    load_plant_config,
    paper_plant,
    sitl_plant,
)
from tricopter_common.runtime import (
    StopFlag,
    add_fleet_args,
    add_realtime_arg,
    fleet_ids,
    fleet_name,
    open_session_realtime,
    setup_logging,
)
from tricopter_common.sensor_params import SensorProfile, suite_from_args
from tricopter_common.sensor_profile import add_sensor_args
from tricopter_common.transport import add_zenoh_args, options_from_args


def rest_height(contact: GroundContact) -> float:
    """Base CM height when resting level on the ground."""
    return contact.rest_height_m


def load_kernels(log, report, sensors: tuple[str, ...] = ()) -> int:
    """Load the plant's kernels, compiling them on a first start; ``report(progress, text)`` at most
    every 0.25 s and at the end; ``sensors``: the sensor models' kernel set, if any. Returns how
    many are loaded."""
    last = [-1.0]

    def on_progress(p: jit.Progress) -> None:
        now = time.perf_counter()
        if now - last[0] >= 0.25 or p.done == p.total:
            last[0] = now
            report(p, "compiling kernels (first start only)" if p.compiled else "loading kernels")

    p = jit.load(PLANT + sensors, progress=on_progress)
    if p.compiled:
        log.info("compiled %d of %d kernels in %.1f s (first start only; later starts load them)",
                 p.compiled, p.total, p.seconds)
    return p.total


def build_config(args: argparse.Namespace) -> tuple[PlantConfig, NDArray[np.float64]]:
    if args.config:
        cfg = load_plant_config(args.config)
    elif args.preset == "paper":
        cfg = paper_plant(wind=args.wind, step_s=args.step)
    else:
        cfg = sitl_plant(wind=args.wind, step_s=args.step)
    if args.config and args.wind:
        cfg = cfg.replace(wind=WindParams(kind="fresh_breeze"))
    if args.home:
        try:
            lat, lon, alt = (float(v) for v in args.home.split(","))
        except ValueError:
            raise ParameterError(f"--home: expected LAT,LON,ALT, got {args.home!r}") from None
        cfg = cfg.replace(home=HomePosition(lat, lon, alt))
    if args.noise:
        cfg = cfg.replace(noise=SensorNoise(enabled=True))
    # the SITL preset flies its pack (plant/battery.py); the paper's vehicle an ideal one; a file says
    battery = args.battery if args.battery is not None else (not args.config and args.preset == "sitl") or None
    if battery is not None and battery != cfg.battery.enabled:
        cfg = cfg.replace(battery=cfg.battery.replace(enabled=battery))
    if args.initial == "paper":
        y0 = paper_initial_state()
    else:
        z = rest_height(cfg.contact) if cfg.contact.enabled else 0.0
        y0 = make_state(x=(0.0, 0.0, z))
    return cfg, y0


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="tricopter-plant", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    add_fleet_args(p, "in this plant")
    p.add_argument("--preset", choices=("sitl", "paper"), default="sitl",
                   help="sitl: ground contact and actuator limits on; paper: Section V")
    p.add_argument("--config", default=None, metavar="TOML", help="a PlantConfig file instead of a preset")
    p.add_argument("--wind", action="store_true", help="the fresh-breeze wind (default calm)")
    p.add_argument("--home", default=None, metavar="LAT,LON,ALT",
                   help="where the world origin is on Earth (default PX4 SITL's 47.397742,8.545594,488)")
    p.add_argument("--noise", action="store_true", help="add the preset's sensor noise to the published state "
                   "(truth only; --sensors indoor models the sensors instead)")
    add_sensor_args(p)
    p.add_argument("--battery", action=argparse.BooleanOptionalAction, default=None,
                   help="model the battery (plant/battery.py; default: on for the sitl preset, off for paper, "
                        "a --config file's [battery] enabled)")
    p.add_argument("--initial", choices=("ground", "paper"), default="ground",
                   help="ground: resting at the origin; paper: Section V's upside-down start")
    p.add_argument("--rate", type=float, default=1000.0, help="control rate [Hz] (default 1000)")
    p.add_argument("--step", type=float, default=0.0005, help="RK4 step [s] (default 0.0005)")
    p.add_argument("--speed", type=float, default=0.0,
                   help="pace at SPEED x real time (default 0: lockstep, as fast as possible)")
    p.add_argument("--grace", type=float, default=0.5,
                   help="lockstep: wall seconds to wait for a command before free-running (default 0.5)")
    p.add_argument("--catch-up", type=float, default=0.02,
                   help="paced: wall seconds a command may be late and still apply to its period (default 0.02)")
    p.add_argument("--actuator-timeout", type=float, default=0.1,
                   help="paced: simulated seconds without commands before the rotors stop (default 0.1)")
    p.add_argument("--duration", type=float, default=0.0, help="stop after this simulated time (0: run until stopped)")
    p.add_argument("--record", default=None, metavar="NPZ", help="write t, y, u of every period at exit")
    p.add_argument("--timing", default=None, metavar="NPZ",
                   help="paced: write each period's wall start time and whether its command was late, at exit")
    p.add_argument("--wait-peer", type=float, default=30.0,
                   help="wall seconds to wait for the autopilot to subscribe before time starts (0: until it does; "
                        "default 30)")
    p.add_argument("--log-level", default="INFO")
    add_zenoh_args(p)
    add_realtime_arg(p)
    args = p.parse_args(argv)
    if not (math.isfinite(args.catch_up) and args.catch_up >= 0):
        p.error(f"--catch-up must be finite and >= 0, got {args.catch_up}")
    if not (math.isfinite(args.wait_peer) and args.wait_peer >= 0):
        p.error(f"--wait-peer must be finite and >= 0, got {args.wait_peer}")
    for name in ("rate", "step", "grace", "actuator_timeout"):
        v = getattr(args, name)
        if not (math.isfinite(v) and v > 0):
            p.error(f"--{name.replace('_', '-')} must be finite and > 0, got {v}")
    if not (math.isfinite(args.speed) and args.speed >= 0):
        p.error(f"--speed must be finite and >= 0, got {args.speed}")
    if not (math.isfinite(args.duration) and args.duration >= 0):
        p.error(f"--duration must be finite and >= 0, got {args.duration}")
    args.ids = fleet_ids(p, args)
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    ids = args.ids
    log = setup_logging(fleet_name("plant", ids), args.log_level)
    try:
        cfg, y0 = build_config(args)
        steps_per_period(args.rate, cfg.step_s)
        suite = suite_from_args(args, home=cfg.home)  # the magnetic field is the home's
        on_sensors = suite.kind != SensorProfile.TRUTH
        if on_sensors:
            from plant.sensor_models import pack_sensors

            pack_sensors(suite, args.rate, cfg.vehicle.g)  # the sensors' rates and latencies against the period
        pacing = PacingConfig(dt_s=1.0 / args.rate, speed=args.speed, grace_s=args.grace, catch_up_s=args.catch_up,
                              actuator_timeout_s=args.actuator_timeout)
    except (ParameterError, OSError, ValueError) as exc:
        log.error("bad configuration: %s", exc)
        return 2
    stop = StopFlag()
    # The session first, then the kernels: the launcher sees the progress of a first start's compile.
    rt = args.realtime and args.speed > 0
    if args.realtime and not rt:
        log.warning("--realtime is for paced runs (--speed > 0): a lockstep loop runs flat out, and at real-time "
                    "priority it would starve every other process; ignored")
    session, rt = open_session_realtime(options_from_args(args, ids[0], "plant"), log, lambda: bool(stop), rt)
    if session is None:
        return 0
    pub_status = [session.declare_publisher(topics.PLANT_STATUS.key(v)) for v in ids]

    def booting(p: jit.Progress, text: str) -> None:
        for v, pub in zip(ids, pub_status, strict=True):
            pub.put(msg.encode(msg.Kind.PLANT_STATUS, {
                "mode": int(msg.PlantMode.BOOTING), "kernels_done": p.done, "kernels_total": p.total,
                "speed": args.speed, "text": text}, seq=0, t_ns=0, vehicle=v))

    kernels_loaded = load_kernels(log, booting, sensor_kernels(suite.has_gnss) if on_sensors else ())
    label = ", ".join((args.config or args.preset, "fresh-breeze wind" if args.wind else "calm wind",
                       f"paced at {args.speed:g}x" if args.speed > 0 else "lockstep"))
    opts = NodeOptions(ids=ids, rate_hz=args.rate, pacing=pacing, duration_s=args.duration, record_path=args.record,
                       timing_path=args.timing, kernels_loaded=kernels_loaded, realtime=rt, label=label)
    node = PlantNode(session, log, stop, opts, cfg, y0, suite if on_sensors else None, pub_status)
    try:
        node.wait_for_peer(args.wait_peer)
        node.run()
    finally:
        node.close()
        session.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
