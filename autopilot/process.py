"""`tricopter-autopilot`: flight modes, references and the paper's controllers on the plant's time.

It answers every plant state with one actuator command (same sequence number), so the plant can
run in lockstep. The control loop runs at the rate of the states (1 kHz): the vectoring loops
need >= 500 Hz for the paper's gains, and allocation and pose control run in the same update at
the same rate, because (8)'s output is what the VA loops track: holding it for several VA
periods would put a zero-order-hold lag inside the fastest loop, and the whole update costs only
a few microseconds (bench/sim_speed.py).

Commands and setpoints are applied between states, on the state's simulated time. State loss
(no state within COM_STATE_TO of wall clock) is a failsafe: the vehicle is disarmed (the plant
stops the rotors anyway when commands stop) and the reason is logged and published.
"""

from __future__ import annotations

import argparse
import math
import queue
import sys
import time

import numpy as np
from numpy.typing import NDArray

from autopilot.config import ControllerGains
from autopilot.controller import TricopterController
from autopilot.mission import item_from_record
from autopilot.modes import FlightManager
from autopilot.params import SPECS, ParamError, ParamStore
from tricopter_common import messages as msg
from tricopter_common import topics
from tricopter_common.messages import Command, FlightMode, Result
from tricopter_common.params import GroundContact, VehicleParams, paper_model_errors, paper_vehicle, sitl_vehicle
from tricopter_common.runtime import StopFlag, quiet_gc, setup_logging, write_npz
from tricopter_common.transport import add_zenoh_args, options_from_args


def gains_from(params: ParamStore) -> ControllerGains:
    p = params
    return ControllerGains(K_Q=(p["ATT_KQ_X"], p["ATT_KQ_Y"], p["ATT_KQ_Z"]),
                           K_omega=(p["ATT_KW_X"], p["ATT_KW_Y"], p["ATT_KW_Z"]), k_x=p["POS_KX"],
                           k_v=p["POS_KV"], gamma=p["VA_GAMMA"], Lambda=p["VA_LAMBDA"], eta=p["VA_ETA"])


class Autopilot:
    """The process's pure core: state in, actuator torques out; commands and setpoints."""

    def __init__(self, model: VehicleParams, params: ParamStore, rate_hz: float, rest_height_m: float) -> None:
        self.params = params
        self.ctl = TricopterController(model, gains_from(params), rate_hz)
        self.fm = FlightManager(params, model.spin_sign, rest_height_m)
        self._pver = params.version
        self.t = 0.0
        self.y: NDArray[np.float64] | None = None

    def on_state(self, t: float, y: NDArray[np.float64]) -> NDArray[np.float64]:
        self.t, self.y = t, y
        if self.params.version != self._pver:
            self._pver = self.params.version
            self.ctl.set_gains(gains_from(self.params))
        out = self.fm.update(t, y)
        if out.kind == "hold":
            return self.ctl.hold_vas(y, out.spin_rad_s)
        return self.ctl.update(y, out.ref)

    def command(self, cmd: int, p: tuple[float, ...], name: str, state_age_s: float = 0.0) -> tuple[Result, str, float]:
        """(result, text, value). Parameter commands here; flight commands to the FlightManager.

        state_age_s: wall time since the last plant state; arming with a stale state is refused."""
        if cmd == Command.PARAM_SET:
            try:
                v = self.params.set(name, p[0])
                return Result.ACCEPTED, name, v
            except ParamError as exc:
                return Result.DENIED, str(exc), self.params.values.get(name, math.nan)
        if cmd == Command.PARAM_GET:
            if name not in self.params.values:
                return Result.DENIED, f"unknown parameter {name!r}", math.nan
            return Result.ACCEPTED, name, self.params[name]
        if cmd == Command.PARAM_LIST:
            return Result.ACCEPTED, f"{len(SPECS)} parameters", float(len(SPECS))
        if self.y is None and cmd == Command.MISSION_SET:  # an upload needs no vehicle state
            r, text = self.fm.mission.commit(self.fm, int(p[0]), int(p[1])) if all(map(math.isfinite, p[:2])) \
                else (Result.DENIED, "mission set: mission id and count needed")
            return r, text, math.nan
        if self.y is None:
            return Result.TEMPORARILY_REJECTED, "no plant state yet", math.nan
        if cmd == Command.ARM and state_age_s > self.params["COM_STATE_TO"] and not p[0] == 1.0:
            return Result.TEMPORARILY_REJECTED, f"arming refused: state stale ({state_age_s:.2f} s)", math.nan
        r, text = self.fm.command(cmd, p, self.t, self.y)
        return r, text, math.nan


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="tricopter-autopilot", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--vehicle-id", type=int, default=0)
    p.add_argument("--preset", choices=("sitl", "paper"), default="sitl",
                   help="the autopilot's model: sitl (dissipative propellers) or paper (Section V, +1 spin)")
    p.add_argument("--model-errors", action="store_true",
                   help="apply Section V's parameter errors to the autopilot's model")
    p.add_argument("--rate", type=float, default=1000.0, help="control rate [Hz]; must match the plant's")
    p.add_argument("--params", default=None, metavar="JSON", help="parameter file (read, and written on every set)")
    p.add_argument("--trajectory", choices=("paper-fig2",), default=None,
                   help="fly a scripted reference from t = 0 (armed, no checks): the paper scenario")
    p.add_argument("--duration", type=float, default=210.0, help="length of the --trajectory [s]")
    p.add_argument("--record", default=None, metavar="NPZ", help="write t, u, diagnostics of every update at exit")
    p.add_argument("--log-level", default="INFO")
    add_zenoh_args(p)
    args = p.parse_args(argv)
    if not (math.isfinite(args.rate) and args.rate > 0):
        p.error(f"--rate must be finite and > 0, got {args.rate}")
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    vid = args.vehicle_id
    log = setup_logging(f"autopilot[{vid}]", args.log_level)
    try:
        params = ParamStore(args.params)
    except ParamError as exc:
        log.error("%s", exc)
        return 2
    truth = paper_vehicle() if args.preset == "paper" else sitl_vehicle()
    model = truth.with_errors(paper_model_errors()) if args.model_errors else truth
    contact = GroundContact()
    ap = Autopilot(model, params, args.rate, contact.ground_z_m - float(np.min(contact.feet_b[:, 2])))
    if args.trajectory == "paper-fig2":
        from autopilot.trajectories import Figure8Roll, Tabulated

        ap.fm.trajectory = Tabulated.of(Figure8Roll(), args.duration, args.rate)
        ap.fm.mode = FlightMode.TRAJECTORY
        ap.fm.armed = True
    # JIT-load the kernels before subscribing, so the first state is answered at once
    ap.ctl.warm_up()
    from autopilot import reference

    reference.warm_up()
    import zenoh

    stop = StopFlag()
    session = zenoh.open(options_from_args(args, vid, "autopilot").build())
    pub_act = session.declare_publisher(topics.ACTUATOR.key(vid), express=True)
    pub_status = session.declare_publisher(topics.STATUS.key(vid))
    pub_reply = session.declare_publisher(topics.REPLY.key(vid))
    pub_param = session.declare_publisher(topics.PARAM.key(vid))
    q_state: queue.SimpleQueue[tuple[float, bytes]] = queue.SimpleQueue()
    q_events: queue.SimpleQueue[tuple[str, bytes]] = queue.SimpleQueue()
    subs = [
        session.declare_subscriber(topics.STATE.key(vid),
                                   lambda s: q_state.put((time.perf_counter(), s.payload.to_bytes()))),
        session.declare_subscriber(topics.COMMAND.key(vid), lambda s: q_events.put(("command", s.payload.to_bytes()))),
        session.declare_subscriber(topics.SETPOINT.key(vid), lambda s: q_events.put(("setpoint", s.payload.to_bytes()))),
        # mission items go through the same queue as the command that commits them, so they arrive first
        session.declare_subscriber(topics.MISSION.key(vid), lambda s: q_events.put(("mission", s.payload.to_bytes()))),
    ]
    drops = msg.DropCounter(log)
    replied: dict[int, bytes] = {}  # recent request ids -> their reply, for resent commands
    deferred: dict[int, tuple[float, bytes]] = {}  # commands waiting for their data: id -> (first seen, msg)
    enc_act = msg.FastEncoder(msg.Kind.ACTUATOR, vid)
    loop_us = np.zeros(1000)  # ring buffer of the last 1000 loop latencies
    n_loop = 0
    rec_t: list[float] = []
    rec_u: list[NDArray] = []
    rec_aux: list[NDArray] = []
    last_state_wall = time.perf_counter()
    last_status_wall = 0.0
    last_seq = -1
    state_lost = False
    skipped = 0  # stale states not answered because a newer one was waiting
    log.info("vehicle %d: %s model%s, %g Hz; waiting for states on %s", vid, args.preset,
             " with Section V's errors" if args.model_errors else "", args.rate, topics.STATE.key(vid))

    events_sent = 0
    reached_sent = 0

    def publish_status(t_ns: int) -> None:
        """The status; one per event since the last call, so every event's text reaches the bridge
        (a status carries one text, and one update can make several: "offboard lost", "landing")."""
        nonlocal events_sent
        fm = ap.fm
        new = min(fm.n_events - events_sent, len(fm.events))
        events_sent = fm.n_events
        for text, severity in fm.events[len(fm.events) - new:-1]:
            _publish_status(t_ns, text, severity)
        _publish_status(t_ns, fm.text, fm.severity)

    def _publish_status(t_ns: int, text: str, severity: msg.Severity) -> None:
        fm = ap.fm
        ref = fm.ref.sample(ap.t) if fm.ref is not None else None
        lu = loop_us[:min(n_loop, loop_us.size)] if n_loop else np.zeros(1)
        pub_status.put(msg.encode(msg.Kind.STATUS, {
            "mode": int(fm.mode), "armed": int(fm.armed), "landed": int(fm.landed), "failsafe": fm.failsafe,
            "x_ref": ref[0:3] if ref is not None else np.full(3, np.nan),
            "q_ref": ref[9:13] if ref is not None else np.full(4, np.nan),
            "loop_p50_us": float(np.percentile(lu, 50)), "loop_p99_us": float(np.percentile(lu, 99)),
            "loop_max_us": float(lu.max()), "state_age_s": time.perf_counter() - last_state_wall,
            "dropped": drops.total, "rejected_setpoints": fm.rejected_setpoints, "text": text[:63],
            "mission_id": fm.mission.store.mission_id, "mission_count": len(fm.mission.items),
            "mission_seq": fm.mission.current if fm.mission.items else -1, "mission_reached": fm.mission.reached,
            "mission_reached_n": fm.mission.reached_n & 0xFFFF, "mission_state": int(fm.mission.state),
            "kernels": int(msg.Kernels.HOLD | msg.Kernels.FLIGHT), "severity": int(severity),
        }, seq=max(last_seq, 0), t_ns=t_ns, vehicle=vid))

    def handle_event(kind: str, b: bytes, apply: bool = True) -> None:
        if kind == "mission":
            try:
                h, rec = msg.decode(b, msg.Kind.MISSION_ITEM)
                why = ap.fm.mission.store.stage(int(rec["mission_id"]), int(rec["seq"]), int(rec["count"]),
                                                item_from_record(rec))
            except (msg.MessageError, ValueError) as exc:
                why = str(exc)
                if isinstance(exc, msg.MessageError):
                    drops.drop(topics.MISSION.name, exc)
            if why:  # the commit will then find the item missing and say so
                log.warning("mission item refused: %s", why)
            return
        if kind == "command":
            try:
                h, rec = msg.decode(b, msg.Kind.COMMAND)
            except msg.MessageError as exc:
                drops.drop(topics.COMMAND.name, exc)
                return
            cmd, rid = int(rec["command"]), int(rec["request_id"])
            if rid in replied:  # a resend: answer again, do not run it twice
                pub_reply.put(replied[rid])
                return
            name = msg.text(rec["name"])
            p = tuple(float(v) for v in rec["params"])
            if cmd == Command.MISSION_SET and all(map(math.isfinite, p[:2])) and \
                    not ap.fm.mission.store.complete(int(p[0]), int(p[1])):
                # its items may still be on their way (another key): retry for up to 0.5 s
                first = deferred.get(rid, (time.perf_counter(), b))[0]
                if time.perf_counter() - first < 0.5:
                    deferred[rid] = (first, b)
                    return
            deferred.pop(rid, None)
            r, text, value = ap.command(cmd, p, name, time.perf_counter() - last_state_wall)
            if cmd in (Command.PARAM_GET, Command.PARAM_SET, Command.PARAM_LIST):
                names = [s.name for s in SPECS] if cmd == Command.PARAM_LIST else ([name] if name in params.values else [])
                for nm in names:
                    spec = next(s for s in SPECS if s.name == nm)
                    pub_param.put(msg.encode(msg.Kind.PARAM, {
                        "index": [s.name for s in SPECS].index(nm), "count": len(SPECS), "value": params[nm],
                        "ptype": int(msg.ParamType.INTEGER if spec.integer else msg.ParamType.REAL),
                        "min": spec.lo, "max": spec.hi, "name": nm}, seq=rid, t_ns=int(ap.t * 1e9), vehicle=vid))
            if r != Result.ACCEPTED:
                log.info("command %d refused (%s): %s", cmd, r.name, text)
            reply = msg.encode(msg.Kind.REPLY, {"request_id": rid, "command": cmd, "result": int(r),
                                                "value": value, "text": text}, seq=rid, t_ns=int(ap.t * 1e9), vehicle=vid)
            replied[rid] = reply
            while len(replied) > 64:
                replied.pop(next(iter(replied)))
            pub_reply.put(reply)
            publish_status(int(ap.t * 1e9))
        else:
            try:
                h, rec = msg.decode(b, msg.Kind.SETPOINT)
            except msg.MessageError as exc:
                drops.drop(topics.SETPOINT.name, exc)
                ap.fm.rejected_setpoints += 1
                ap.fm.text, ap.fm.severity = f"setpoint rejected: {exc}"[:63], msg.Severity.WARNING
                publish_status(int(ap.t * 1e9))
                return
            if ap.y is None:
                return
            why = ap.fm.setpoint(int(rec["mask"]), rec["x_w"], rec["q_wb"], rec["v_ff"], rec["a_ff"], ap.t, ap.y,
                                 apply=apply)
            if why:
                publish_status(int(ap.t * 1e9))

    quiet_gc()
    try:
        while not stop:
            try:
                t_rx, b = q_state.get(timeout=0.02)
            except queue.Empty:
                b = None
            # Commands (in order) and setpoints (only the newest of those queued: a stream of
            # setpoints must never back up behind the control loop), before the next update.
            sps: list[bytes] = []
            for _ in range(256):  # bounded per period
                try:
                    kind, payload = q_events.get_nowait()
                except queue.Empty:
                    break
                if kind == "setpoint":
                    sps.append(payload)
                else:
                    handle_event(kind, payload)
            for payload in [b for _, b in deferred.values()]:
                handle_event("command", payload)
            for i, payload in enumerate(sps):  # every one checked, the newest applied
                handle_event("setpoint", payload, apply=i == len(sps) - 1)
            now = time.perf_counter()
            if b is None:
                if not state_lost and now - last_state_wall > params["COM_STATE_TO"] and last_seq >= 0:
                    state_lost = True
                    ap.fm.fail(f"plant state lost ({now - last_state_wall:.2f} s)")
                    log.error("plant state lost: no state for %.2f s (COM_STATE_TO)", now - last_state_wall)
                    publish_status(int(ap.t * 1e9))
                if now - last_status_wall > 0.5:
                    publish_status(int(ap.t * 1e9))
                    last_status_wall = now
                continue
            # Behind (paced plant, busy machine)? Answer only the newest valid state: every queued
            # one is checked (and counted if malformed), the older valid ones are skipped.
            got = None
            for _ in range(1000):
                try:
                    h = msg.decode_header(b, msg.Kind.STATE)
                    y = np.array(msg.floats(b, msg.Kind.STATE)[:34])
                    if got is not None:
                        skipped += 1
                    got = (h, y)
                except msg.MessageError as exc:
                    drops.drop(topics.STATE.name, exc)
                try:
                    t_rx, b = q_state.get_nowait()
                except queue.Empty:
                    break
            if got is None:
                continue
            h, y = got
            if state_lost or h.seq < last_seq:
                # the plant came back (or restarted): start afresh from what it says now
                log.info("plant state back at t=%.3f s (seq %d)", h.t_ns * 1e-9, h.seq)
                state_lost = False
                ap.fm.clear_failsafe()
                ap.ctl.reset()
            last_state_wall = now
            last_seq = h.seq
            t = h.t_ns * 1e-9
            u = ap.on_state(t, y)
            enc_act.rec["state_seq"] = h.seq
            enc_act.rec["armed"] = int(ap.fm.armed)
            pub_act.put(enc_act.pack(h.seq, h.t_ns, u))
            loop_us[n_loop % loop_us.size] = (time.perf_counter() - t_rx) * 1e6
            n_loop += 1
            if args.record:
                rec_t.append(t)
                rec_u.append(u.copy())
                rec_aux.append(ap.ctl.aux.copy())
            if now - last_status_wall > 0.1 or ap.fm.n_events != events_sent or \
                    ap.fm.mission.reached_n != reached_sent:  # every item reached, as it happens
                reached_sent = ap.fm.mission.reached_n
                publish_status(h.t_ns)
                last_status_wall = now
    finally:
        log.info("stopping; %d messages dropped, %d stale states skipped", drops.total, skipped)
        if args.record:
            write_npz(args.record, t=np.array(rec_t), u=np.array(rec_u), aux=np.array(rec_aux))
        for s in subs:
            s.undeclare()
        session.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
