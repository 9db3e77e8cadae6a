"""`tricopter-plant`: the physics process. It owns simulated time.

Each control period it publishes the state (stamped with the simulated time in ns and the period
number as sequence) and applies the actuator command answering that state.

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

from plant.dynamics import pack_plant
from plant.integrator import advance, new_work, steps_per_period
from plant.kernels import PLANT
from plant.sensors import Sensors
from plant.state import make_state
from tricopter_common import jit, so3, topics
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
from tricopter_common.runtime import StopFlag, quiet_gc, setup_logging, sleep_until, write_npz
from tricopter_common.transport import add_zenoh_args, open_session, options_from_args


def rest_height(contact: GroundContact) -> float:
    """Base CM height when resting level on the ground."""
    return contact.rest_height_m


class PlantSim:
    """The stepping core: state, integer time, one control period per step. No transport."""

    def __init__(self, cfg: PlantConfig, y0: NDArray[np.float64], rate_hz: float) -> None:
        self.steps = steps_per_period(rate_hz, cfg.step_s)
        jit.load(PLANT)  # a no-op once loaded (the process loads them first, showing progress)
        self.cfg = cfg
        self.P = pack_plant(cfg)
        self.dt = 1.0 / rate_hz
        self.dt_ns = int(round(1e9 / rate_hz))
        self.y = np.array(y0, dtype=float)
        self.k = 0
        self.work = new_work()
        self.u_applied = np.zeros(9)
        self._hold: NDArray[np.float64] | None = None  # VA attitudes held while the rotors are stopped

    @property
    def t(self) -> float:
        return self.k * self.dt  # the same expression as the one-process runner

    @property
    def t_ns(self) -> int:
        return self.k * self.dt_ns

    def step(self, u: NDArray[np.float64]) -> None:
        self._hold = None
        self.u_applied[:] = u
        advance(self.t, self.y, self.u_applied, self.P, self.cfg.step_s, self.steps, self.work)
        self.k += 1

    def step_stopped(self) -> None:
        """One period with the rotors stopped: gimbal servos hold the VAs, propellers braked."""
        u = self.stopped_torque()
        hold = self._hold
        self.step(u)
        self._hold = hold

    def stopped_torque(self) -> NDArray[np.float64]:
        y = self.y
        if self._hold is None:
            self._hold = np.stack([so3.quat_to_rot(y[13 + 7 * i:17 + 7 * i]) for i in range(3)])
        u = np.zeros(9)
        Jp = self.cfg.vehicle.J_p
        d, mp = self.cfg.vehicle.d, self.cfg.vehicle.m_p
        j_eff = Jp[0, 0] + mp * d * d
        kp, kd = j_eff * (2 * math.pi * 5.0) ** 2, 2 * 0.8 * j_eff * (2 * math.pi * 5.0)
        w_b = y[10:13]
        for i in range(3):
            Qi = so3.quat_to_rot(y[13 + 7 * i:17 + 7 * i])
            wi = y[17 + 7 * i:20 + 7 * i]
            e = so3.vee(self._hold[i].T @ Qi - Qi.T @ self._hold[i])
            w_rel = wi - Qi.T @ w_b
            tau = -kp * e - kd * w_rel
            brake = -Jp[2, 2] / 0.05 * wi[2]  # propeller brake, 50 ms time constant
            lim = self.cfg.limits
            if lim.enabled:
                brake = max(-lim.spin_torque_max_nm, min(lim.spin_torque_max_nm, brake))
            u[3 * i:3 * i + 3] = (tau[0], tau[1], brake)
        return u


def load_kernels(log, report) -> int:
    """Load the plant's kernels, compiling them on a first start; ``report(progress, text)`` at most
    every 0.25 s and at the end. Returns how many are loaded."""
    last = [-1.0]

    def on_progress(p: jit.Progress) -> None:
        now = time.perf_counter()
        if now - last[0] >= 0.25 or p.done == p.total:
            last[0] = now
            report(p, "compiling kernels (first start only)" if p.compiled else "loading kernels")

    p = jit.load(PLANT, progress=on_progress)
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
    p.add_argument("--vehicle-id", type=int, default=0)
    p.add_argument("--preset", choices=("sitl", "paper"), default="sitl",
                   help="sitl: ground contact and actuator limits on; paper: Section V")
    p.add_argument("--config", default=None, metavar="TOML", help="a PlantConfig file instead of a preset")
    p.add_argument("--wind", action="store_true", help="the fresh-breeze wind (default calm)")
    p.add_argument("--home", default=None, metavar="LAT,LON,ALT",
                   help="where the world origin is on Earth (default PX4 SITL's 47.397742,8.545594,488)")
    p.add_argument("--noise", action="store_true", help="add the preset's sensor noise to the published state")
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
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    log = setup_logging(f"plant[{args.vehicle_id}]", args.log_level)
    try:
        cfg, y0 = build_config(args)
        steps_per_period(args.rate, cfg.step_s)
    except (ParameterError, OSError) as exc:
        log.error("bad configuration: %s", exc)
        return 2
    stop = StopFlag()
    vid = args.vehicle_id
    # The session first, then the kernels: the launcher sees the progress of a first start's compile.
    session = open_session(options_from_args(args, vid, "plant"), log, stop=lambda: bool(stop))
    if session is None:
        return 0
    pub_status = session.declare_publisher(topics.PLANT_STATUS.key(vid))
    kernels_loaded = load_kernels(log, lambda p, text: pub_status.put(msg.encode(msg.Kind.PLANT_STATUS, {
        "mode": int(msg.PlantMode.BOOTING), "kernels_done": p.done, "kernels_total": p.total, "speed": args.speed,
        "text": text}, seq=0, t_ns=0, vehicle=vid)))
    sim = PlantSim(cfg, y0, args.rate)
    pub_state = session.declare_publisher(topics.STATE.key(vid), express=True)
    pub_tel = session.declare_publisher(topics.TELEMETRY.key(vid))
    q_act: queue.SimpleQueue[bytes] = queue.SimpleQueue()
    sub = session.declare_subscriber(topics.ACTUATOR.key(vid), lambda s: q_act.put(s.payload.to_bytes()))
    drops = msg.DropCounter(log)
    rec_t: list[float] = []
    rec_y: list[NDArray] = []
    rec_u: list[NDArray] = []
    mode = msg.PlantMode.PACED if args.speed > 0 else msg.PlantMode.LOCKSTEP
    timeouts = 0
    n_stop = int(round(args.duration * args.rate)) if args.duration > 0 else -1
    enc_state = msg.FastEncoder(msg.Kind.STATE, vid)
    log.info("vehicle %d: %s, %s wind, %s; listening for actuator commands on %s", vid,
             args.config or args.preset, "fresh-breeze" if args.wind else "calm",
             f"paced at {args.speed:g}x" if args.speed > 0 else "lockstep", topics.ACTUATOR.key(vid))

    noise = Sensors(cfg.noise) if cfg.noise.enabled else None

    def publish_state() -> None:
        enc_state.set("plant_mode", int(mode))
        b = enc_state.pack(sim.k, sim.t_ns, sim.y if noise is None else noise.measure(sim.y), sim.u_applied)
        pub_state.put(b)
        if sim.k % topics.TELEMETRY_DECIMATION == 0:
            pub_tel.put(b)

    def publish_status(text: str = "") -> None:
        rtf = sim.t / max(time.perf_counter() - wall0, 1e-9)
        pub_status.put(msg.encode(msg.Kind.PLANT_STATUS, {
            "mode": int(mode), "dropped": drops.total, "timeouts": timeouts, "speed": args.speed,
            "rtf": rtf, "kernels_done": kernels_loaded, "kernels_total": kernels_loaded, "text": text},
            seq=sim.k, t_ns=sim.t_ns, vehicle=vid))

    def take_command(want_seq: int, timeout: float) -> NDArray | None:
        """The command answering state want_seq, waiting up to timeout (wall s); None if none."""
        deadline = time.perf_counter() + timeout
        while True:
            left = deadline - time.perf_counter()
            try:
                b = q_act.get(timeout=left) if left > 0 else q_act.get_nowait()
            except queue.Empty:
                return None
            try:
                h = msg.decode_header(b, msg.Kind.ACTUATOR)
                u = msg.floats(b, msg.Kind.ACTUATOR)
            except msg.MessageError as exc:
                drops.drop(topics.ACTUATOR.name, exc)
                continue
            if h.seq == want_seq:
                return np.array(u[:9])
            # a command for an older state (after a free-run): stale, drop it silently

    def do_step(u: NDArray | None) -> None:
        """Advance one period with u (None: rotors stopped), recording what was applied."""
        y_before = sim.y.copy() if args.record else None
        t_before_ns = sim.t_ns
        if u is None:
            sim.step_stopped()
        else:
            sim.step(u)
        if args.record:
            rec_t.append(t_before_ns * 1e-9)
            rec_y.append(y_before)
            rec_u.append(sim.u_applied.copy())

    # start the clock once the autopilot listens (or after --wait-peer)
    t_wait = time.perf_counter()
    wait_peer = math.inf if args.wait_peer <= 0 else args.wait_peer
    while not stop and not pub_state.matching_status.matching and time.perf_counter() - t_wait < wait_peer:
        time.sleep(0.005)
    if not pub_state.matching_status.matching:
        log.warning("no autopilot subscribed after %.1f s: starting anyway", args.wait_peer)
    quiet_gc()
    wall0 = time.perf_counter()
    tim_start: list[float] = []
    tim_late: list[bool] = []
    last_status = -1.0
    last_cmd_t = 0.0  # the actuator timeout counts from the start
    u_hold = np.zeros(9)
    try:
        while not stop and sim.k != n_stop:
            publish_state()
            if sim.t - last_status >= 0.5:
                publish_status()
                last_status = sim.t
            if args.speed > 0:  # paced
                deadline = wall0 + (sim.k + 1) * sim.dt / args.speed
                # Lockstep at real time, as PX4 SITL does: wait for this state's command until its
                # deadline and up to --catch-up past it. A late command is still applied to its own
                # period; the deadlines are absolute, so the next periods catch up. Only then is the
                # previous command held. The catch-up wait applies after a miss too: a speed the
                # machine cannot reach (--speed 10 on 2 vCPUs) keeps every deadline in the past, and
                # not waiting then starved the autopilot of its own states until the rotors stopped
                # (seen here at 1.9x). Once the actuator timeout has fired (autopilot gone), no wait.
                grace = args.catch_up if mode != msg.PlantMode.ACTUATOR_TIMEOUT else 0.0
                u = take_command(sim.k, max(0.0, deadline - time.perf_counter()) + grace)
                if u is not None:
                    u_hold, last_cmd_t = u, sim.t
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
                    tim_late.append(u is None)
                do_step(None if mode == msg.PlantMode.ACTUATOR_TIMEOUT else u_hold)
            elif mode == msg.PlantMode.LOCKSTEP:
                u = take_command(sim.k, args.grace)
                if u is None:
                    mode = msg.PlantMode.FREE_RUN
                    timeouts += 1
                    log.warning("t=%.3f s: no actuator command within %.2f s: free-running, rotors stopped",
                                sim.t, args.grace)
                    publish_status("lockstep lost: free-running, rotors stopped")
                    free0 = time.perf_counter() - sim.t
                    continue
                do_step(u)
            else:  # free run, paced at real time, until a command answers the latest state
                sleep_until(free0 + sim.t + sim.dt)
                u = take_command(sim.k, 0.0)
                if u is not None:
                    mode = msg.PlantMode.LOCKSTEP
                    log.info("t=%.3f s: actuator commands back: lockstep", sim.t)
                    publish_status("lockstep resumed")
                    do_step(u)
                else:
                    do_step(None)
        if sim.k == n_stop:
            publish_state()
            if args.record:
                rec_t.append(sim.t_ns * 1e-9)
                rec_y.append(sim.y.copy())
                rec_u.append(np.full(9, np.nan))
    finally:
        publish_status("stopping")
        wall = time.perf_counter() - wall0
        log.info("stopped at t=%.3f s after %.2f s wall (%.1fx real time); %d dropped, %d timeouts",
                 sim.t, wall, sim.t / max(wall, 1e-9), drops.total, timeouts)
        if args.timing:
            write_npz(args.timing, start_s=np.array(tim_start), late=np.array(tim_late),
                      period_s=sim.dt / max(args.speed, 1e-9))
        if args.record:
            write_npz(args.record, t=np.array(rec_t), y=np.array(rec_y), u=np.array(rec_u), wall_s=wall)
            log.info("recorded %d periods to %s", len(rec_t), args.record)
        sub.undeclare()
        session.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
