"""`tricopter-plant`: the physics process of a fleet of vehicles (one by default). It owns simulated time.

Each control period it publishes the states of all its vehicles in one message (stamped with the
simulated time in ns and the period number as sequence) and applies the autopilot's one message of
commands answering it (plant/fleet.py steps them). With --sensors indoor it publishes the
vehicles' sensor readings instead (plant/sensor_models.py, topic SENSORS), and the truth only on
TELEMETRY, which the autopilot does not read. Each vehicle's telemetry and plant status go to
its own keys. A vehicle the autopilot has no command for (its state was refused) has its rotors
stopped; the others fly on.

Lockstep (default): period k advances only when the command for state k has arrived, so a run
is deterministic and as fast as the processes allow. If no command comes within --grace seconds
of wall clock, time runs on without it (paced at real time) with the rotors stopped (gimbals
hold, propellers braked, as servos and ESCs do on signal loss), and lockstep resumes as soon as a
command answers the latest state.

Paced (--speed F): time advances at F x wall clock. Each period waits for its own command until
its deadline, and up to --catch-up (20 ms) past it, then catches up (lockstep at real time, as
PX4 SITL does); only a command later than that is replaced by the previous one. A speed beyond
what the machine can do runs as fast as lockstep allows. With no command for --actuator-timeout
seconds of simulated time the rotors are stopped.
"""

from __future__ import annotations

import argparse
import math
import queue
import sys
import time

import numpy as np
from numpy.typing import NDArray

from plant.battery import BATTERY_READING_S, battery_message
from plant.fleet import FleetSim
from plant.integrator import steps_per_period
from plant.kernels import PLANT, sensor_kernels
from plant.sensors import Sensors
from plant.state import make_state
from tricopter_common import jit, topics
from tricopter_common import messages as msg
from tricopter_common.faults import Fault
from tricopter_common.layout import N_STATE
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
from tricopter_common.receiver import LoopReceiver
from tricopter_common.runtime import (
    Recorder,
    StopFlag,
    add_fleet_args,
    add_realtime_arg,
    fleet_ids,
    fleet_name,
    open_session_realtime,
    quiet_gc,
    realtime_loop,
    setup_logging,
    sleep_until,
    write_npz,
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
        from sitl.scenario import initial_state

        y0 = initial_state()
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
    first, n = ids[0], len(ids)
    log = setup_logging(fleet_name("plant", ids), args.log_level)
    try:
        cfg, y0 = build_config(args)
        steps_per_period(args.rate, cfg.step_s)
        suite = suite_from_args(args, home=cfg.home)  # the magnetic field is the home's
        on_sensors = suite.kind != SensorProfile.TRUTH
        if on_sensors:
            from plant.sensor_models import pack_sensors

            pack_sensors(suite, args.rate, cfg.vehicle.g)  # the sensors' rates and latencies against the period
    except (ParameterError, OSError) as exc:
        log.error("bad configuration: %s", exc)
        return 2
    stop = StopFlag()
    # The session first, then the kernels: the launcher sees the progress of a first start's compile.
    rt = args.realtime and args.speed > 0
    if args.realtime and not rt:
        log.warning("--realtime is for paced runs (--speed > 0): a lockstep loop runs flat out, and at real-time "
                    "priority it would starve every other process; ignored")
    session, rt = open_session_realtime(options_from_args(args, first, "plant"), log, lambda: bool(stop), rt)
    if session is None:
        return 0
    pub_status = [session.declare_publisher(topics.PLANT_STATUS.key(v)) for v in ids]

    def booting(p: jit.Progress, text: str) -> None:
        for v, pub in zip(ids, pub_status, strict=True):
            pub.put(msg.encode(msg.Kind.PLANT_STATUS, {
                "mode": int(msg.PlantMode.BOOTING), "kernels_done": p.done, "kernels_total": p.total,
                "speed": args.speed, "text": text}, seq=0, t_ns=0, vehicle=v))

    kernels_loaded = load_kernels(log, booting, sensor_kernels(suite.has_gnss) if on_sensors else ())
    sim = FleetSim(cfg, np.tile(y0, (n, 1)), args.rate, seeds=list(ids))
    # failure injection (plant/faults.py): faults arrive on their own thread, and are taken between periods
    fault_q: queue.SimpleQueue[tuple[int, bytes]] = queue.SimpleQueue()
    fault_subs = [session.declare_subscriber(topics.FAULT.key(v), lambda s, i=i: fault_q.put((i, s.payload.to_bytes())))
                  for i, v in enumerate(ids)]
    # the exchange: the true states, or (on sensors) only the readings: the truth then goes to
    # TELEMETRY alone, which the autopilot never reads
    pub_states = session.declare_publisher((topics.SENSORS if on_sensors else topics.STATES).key(first), express=True)
    sensors = None
    if on_sensors:
        from plant.sensor_models import SensorModels

        # vehicle v's sensors are seeded with seed + v: its readings do not depend on the fleet
        sensors = [SensorModels(suite.replace(seed=suite.seed + v), args.rate, cfg.vehicle.g) for v in ids]
        enc_read = msg.BatchEncoder(msg.Kind.READINGS, first, n)
        rd_r, rd_mode = enc_read.rec["r"], enc_read.rec["plant_mode"]
    pub_tel = [session.declare_publisher(topics.TELEMETRY.key(v)) for v in ids]
    pub_bat = [session.declare_publisher(topics.BATTERY.key(v)) for v in ids] if sim.battery is not None else []
    bat_every = max(1, round(BATTERY_READING_S * args.rate))
    # the commands are read on this thread (tricopter_common/receiver.py) and decoded in place
    rx = LoopReceiver(session, topics.ACTUATORS.key(first))
    dec_act = msg.BatchDecoder(msg.Kind.ACTUATORS, first, n)
    act_u, act_seq = dec_act.field("u"), dec_act.field("state_seq")
    seq_ok = np.zeros(n, dtype=bool)
    all_ok = seq_ok.copy()
    all_ok[:] = True
    all_ok_bytes = all_ok.tobytes()
    drops = msg.DropCounter(log)
    rec = Recorder(t=(), y=(n, N_STATE), u=(n, 9)) if args.record else None
    mode = msg.PlantMode.PACED if args.speed > 0 else msg.PlantMode.LOCKSTEP
    timeouts = 0
    n_stop = int(round(args.duration * args.rate)) if args.duration > 0 else -1
    enc_states = msg.BatchEncoder(msg.Kind.STATES, first, n)
    st_y, st_u, st_mode = enc_states.rec["y"], enc_states.rec["u_applied"], enc_states.rec["plant_mode"]
    sent_mode = [None]  # the plant_mode in the STATES buffer
    enc_tel = [msg.FastEncoder(msg.Kind.STATE, v) for v in ids]
    log.info("vehicle%s %s: %s, %s wind, %s; listening for actuator commands on %s", "s" if n > 1 else "",
             f"{first}-{ids[-1]}" if n > 1 else first, args.config or args.preset,
             "fresh-breeze" if args.wind else "calm",
             f"paced at {args.speed:g}x" if args.speed > 0 else "lockstep", topics.ACTUATORS.key(first))

    # one noise generator per vehicle, each seeded alike: a vehicle's noise does not depend on the fleet
    noise = [Sensors(cfg.noise) for _ in ids] if cfg.noise.enabled else None
    no_stop = np.zeros(n, dtype=bool)
    rec_y_before = np.empty((n, N_STATE))  # --record: the state before each step

    def publish_states() -> None:
        Y = sim.Y if noise is None else np.array([s.measure(y) for s, y in zip(noise, sim.Y, strict=True)])
        if sensors is not None:
            for i, sm in enumerate(sensors):
                rd_r[i] = sm.read(sim.Y[i], sim.k)
                if sim.faults[i].dropped:
                    sim.faults[i].readings(rd_r[i])
            if mode != sent_mode[0]:
                rd_mode[:] = sent_mode[0] = int(mode)
            pub_states.put(enc_read.pack(sim.k, sim.t_ns))
        else:
            st_y[:] = Y  # into the preallocated message
            st_u[:] = sim.U
            if mode != sent_mode[0]:
                st_mode[:] = sent_mode[0] = int(mode)
            pub_states.put(enc_states.pack(sim.k, sim.t_ns))
        if pub_bat and sim.k % bat_every == 0:
            publish_battery()
        if sim.k % topics.TELEMETRY_DECIMATION == 0:
            for i, (enc, pub) in enumerate(zip(enc_tel, pub_tel, strict=True)):
                enc.set("plant_mode", int(mode))
                pub.put(enc.pack(sim.k, sim.t_ns, Y[i], sim.U[i]))

    def publish_battery() -> None:
        assert sim.battery is not None
        for i, (v, pub) in enumerate(zip(ids, pub_bat, strict=True)):
            pub.put(battery_message(sim.battery, i, sim.k, sim.t_ns, v))

    def publish_status(text: str = "") -> None:
        rtf = sim.t / max(time.perf_counter() - wall0, 1e-9)
        for v, pub in zip(ids, pub_status, strict=True):
            pub.put(msg.encode(msg.Kind.PLANT_STATUS, {
                "mode": int(mode), "dropped": drops.total, "timeouts": timeouts, "speed": args.speed,
                "rtf": rtf, "kernels_done": kernels_loaded, "kernels_total": kernels_loaded, "text": text},
                seq=sim.k, t_ns=sim.t_ns, vehicle=v))

    def take_command(want_seq: int, timeout: float) -> tuple[NDArray, NDArray] | None:
        """The commands answering states want_seq, (U, stopped), waiting up to timeout (wall s);
        None if none came."""
        deadline = time.perf_counter() + timeout
        ok = dec_act.ok
        while True:
            b = rx.recv(deadline - time.perf_counter())
            if b is None:
                return None
            try:
                seq, _ = dec_act.decode(b)  # in place: act_u, act_seq, ok
            except msg.MessageError as exc:
                drops.drop(topics.ACTUATORS.name, exc)
                continue
            if not dec_act.all_ok:  # counted whatever period it answers; those vehicles' rotors stop
                drops.drop(topics.ACTUATORS.name, msg.MessageError(
                    "non_finite", f"vehicles {[ids[i] for i in np.flatnonzero(~ok)]}: rotors stopped"))
            if seq != want_seq:
                continue  # a command for an older state (after a free-run): stale, drop it silently
            np.equal(act_seq, want_seq, out=seq_ok)
            if dec_act.all_ok and seq_ok.tobytes() == all_ok_bytes:
                return act_u, None  # the decoder's buffer: used (or copied) before the next decode
            return act_u, ~ok | ~seq_ok

    # --record: a step's row (time and state before it, what it applied) is written after the next
    # states are sent, while the autopilot computes, not between a command and the next states
    rec_t_before = [0.0]
    rec_pending = [False]

    def flush_record() -> None:
        if rec is not None and rec_pending[0]:
            rec.append(rec_t_before[0], rec_y_before, sim.U)
            rec_pending[0] = False

    def before_step() -> None:
        """Once the states are out: the last step's record, and this state for the next one."""
        if rec is not None:
            flush_record()
            rec_t_before[0] = sim.t_ns * 1e-9
            rec_y_before[:] = sim.Y

    def take_faults() -> None:
        """The faults received since the last period, given to their vehicles (a bad one is counted)."""
        while not fault_q.empty():
            i, b = fault_q.get_nowait()
            try:
                h, rec_f = msg.decode(b, msg.Kind.FAULT)
                f = Fault(int(rec_f["kind"]), int(rec_f["instance"]), float(rec_f["value"]), max(int(h.t_ns), 0),
                          float(rec_f["value2"]))
            except msg.MessageError as exc:
                drops.drop(topics.FAULT.name, exc)
                continue
            except ParameterError as exc:
                drops.drop(topics.FAULT.name, msg.MessageError("bad_fault", str(exc)))
                continue
            sim.inject(i, f)

    def do_step(cmd: tuple[NDArray, NDArray | None] | None) -> None:
        """Advance one period with the commands (None: every rotor stopped), recording what was applied."""
        if not fault_q.empty():
            take_faults()
        began = sim.step(sim.U, ~no_stop) if cmd is None else sim.step(*cmd)
        for i, f in began:
            log.warning("t=%.3f s: vehicle %d: fault: %s", sim.t, ids[i], f.describe())
            publish_status(f"vehicle {ids[i]}: fault: {f.describe()}")
        rec_pending[0] = rec is not None

    # start the clock once the autopilot listens (or after --wait-peer)
    t_wait = time.perf_counter()
    wait_peer = math.inf if args.wait_peer <= 0 else args.wait_peer
    while not stop and not pub_states.matching_status.matching and time.perf_counter() - t_wait < wait_peer:
        time.sleep(0.005)
    if not pub_states.matching_status.matching:
        log.warning("no autopilot subscribed after %.1f s: starting anyway", args.wait_peer)
    quiet_gc()
    if rt:
        realtime_loop(log)
    wall0 = time.perf_counter()
    cpu0 = time.process_time()  # every thread of the process (Zenoh's too), for --record
    tim_start: list[float] = []  # --timing (bench/realtime_jitter.py): per paced period, wall s since wall0
    tim_late: list[bool] = []
    tim_pub: list[float] = []  # the states sent
    tim_cmd: list[float] = []  # the commands in (or the wait over)
    last_status = -1.0
    last_cmd_t = 0.0  # the actuator timeout counts from the start
    hold_u = np.zeros((n, 9))  # paced: the last command, held when one is late
    cmd_hold: tuple[NDArray, NDArray | None] = (hold_u, None)
    try:
        while not stop and sim.k != n_stop:
            publish_states()
            if args.timing:
                tim_pub.append(time.perf_counter() - wall0)
            before_step()
            if sim.t - last_status >= 0.5:
                publish_status()
                last_status = sim.t
            if args.speed > 0:  # paced
                deadline = wall0 + (sim.k + 1) * sim.dt / args.speed
                # Lockstep at real time, as PX4 SITL does: wait for this period's commands until its
                # deadline and up to --catch-up past it. A late command is still applied to its own
                # period; the deadlines are absolute, so the next periods catch up. Only then is the
                # previous command held. The catch-up wait applies after a miss too: a speed the
                # machine cannot reach (--speed 10 on 2 vCPUs) keeps every deadline in the past, and
                # not waiting then starved the autopilot of its own states until the rotors stopped
                # (seen here at 1.9x). Once the actuator timeout has fired (autopilot gone), no wait.
                grace = args.catch_up if mode != msg.PlantMode.ACTUATOR_TIMEOUT else 0.0
                cmd = take_command(sim.k, max(0.0, deadline - time.perf_counter()) + grace)
                if args.timing:
                    tim_cmd.append(time.perf_counter() - wall0)
                if cmd is not None:
                    hold_u[:] = cmd[0]  # a copy: cmd[0] is the decoder's buffer
                    cmd_hold, last_cmd_t = (hold_u, cmd[1]), sim.t
                    if mode == msg.PlantMode.ACTUATOR_TIMEOUT:
                        mode = msg.PlantMode.PACED
                        log.info("t=%.3f s: actuator commands back", sim.t)
                elif sim.t - last_cmd_t > args.actuator_timeout and mode != msg.PlantMode.ACTUATOR_TIMEOUT:
                    mode = msg.PlantMode.ACTUATOR_TIMEOUT
                    timeouts += 1
                    log.warning("t=%.3f s: no actuator command for %.3f s (simulated): rotors stopped",
                                sim.t, args.actuator_timeout)
                    publish_status("actuator timeout: rotors stopped")
                sleep_until(deadline)
                if args.timing:
                    tim_start.append(time.perf_counter() - wall0)
                    tim_late.append(cmd is None)
                do_step(None if mode == msg.PlantMode.ACTUATOR_TIMEOUT else cmd_hold)
            elif mode == msg.PlantMode.LOCKSTEP:
                cmd = take_command(sim.k, args.grace)
                if cmd is None:
                    mode = msg.PlantMode.FREE_RUN
                    timeouts += 1
                    log.warning("t=%.3f s: no actuator command within %.2f s: free-running, rotors stopped",
                                sim.t, args.grace)
                    publish_status("lockstep lost: free-running, rotors stopped")
                    free0 = time.perf_counter() - sim.t
                    continue
                do_step(cmd)
            else:  # free run, paced at real time, until a command answers the latest states
                sleep_until(free0 + sim.t + sim.dt)
                cmd = take_command(sim.k, 0.0)
                if cmd is not None:
                    mode = msg.PlantMode.LOCKSTEP
                    log.info("t=%.3f s: actuator commands back: lockstep", sim.t)
                    publish_status("lockstep resumed")
                    do_step(cmd)
                else:
                    do_step(None)
        if sim.k == n_stop:
            publish_states()
            flush_record()
            if rec is not None:
                rec.append(sim.t_ns * 1e-9, sim.Y, np.full((n, 9), np.nan))
    finally:
        publish_status("stopping")
        wall = time.perf_counter() - wall0
        cpu = time.process_time() - cpu0
        log.info("stopped at t=%.3f s after %.2f s wall (%.1fx real time); %d dropped, %d timeouts",
                 sim.t, wall, sim.t / max(wall, 1e-9), drops.total, timeouts)
        if args.timing:
            m = len(tim_start)
            write_npz(args.timing, start_s=np.array(tim_start), late=np.array(tim_late),
                      pub_s=np.array(tim_pub[:m]), cmd_s=np.array(tim_cmd[:m]), period_s=sim.dt / max(args.speed, 1e-9))
        if rec is not None:  # y (periods, vehicles, 34), u (periods, vehicles, 9)
            flush_record()  # stopped after a step
            write_npz(args.record, t=rec.array("t"), y=rec.array("y"), u=rec.array("u"), wall_s=wall, cpu_s=cpu,
                      vehicle_ids=np.array(ids))
            log.info("recorded %d periods to %s", rec.n, args.record)
        rx.close()
        for sub in fault_subs:
            sub.undeclare()
        session.close()
    return 0

if __name__ == "__main__":
    sys.exit(main())
