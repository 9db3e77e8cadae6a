"""The bridge's pure core: MAVLink and Zenoh messages in, MAVLink and Zenoh messages out.

:class:`Bridge` is built from a :class:`BridgeConfig`: its links (gcs_bridge.link.Link, which
send to an address or to their peers through an injected ``transmit``), a ``publish(topic,
bytes)`` for Zenoh, and the wall clocks. ``process.main`` feeds it verified MAVLink messages
(:meth:`Bridge.handle`), Zenoh payloads (:meth:`Bridge.on_zenoh`) and calls :meth:`Bridge.tick`;
the unit tests do the same without sockets or Zenoh.

Time: every vehicle timer (streams, the link status) runs on simulated time from the plant's
telemetry; when the simulation stalls (no plant) for more than 1 s of wall clock, the clock goes on
with wall time so the vehicle keeps heart-beating and can report the failure. Request deadlines,
the mission protocol and the peers' timeout are network timeouts, on the wall clock.

Ready: no HEARTBEAT (nor any stream, nor a status text) goes out until the vehicle is ready: an
autopilot STATUS with ``Kernels.HOLD`` that says it has plant states, a plant state, and the whole
parameter list. What arrives before is held (at most :data:`HELD_MAX` messages) and handled once
ready, so a client that asks for everything at the first heartbeat it sees gets complete answers.
A held request that would act on the vehicle or its links (a forwarded command, PARAM_SET, a
mission upload, clear or set-current, SETUP_SIGNING) is refused as not ready instead, since its
sender may have given up on it long ago.
"""

from __future__ import annotations

import enum
import logging
import math
import struct
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, cast

import numpy as np
from numpy.typing import NDArray
from pymavlink.dialects.v20 import development as mavlink

from gcs_bridge import commands, ext_vision, mission, setpoints, sticks, streams
from gcs_bridge.link import Addr, Link
from gcs_bridge.logs import LogServer
from gcs_bridge.mission import MissionServer
from tricopter_common import messages as msg
from tricopter_common import so3, storage, topics
from tricopter_common.layout import N_STATE
from tricopter_common.messages import Command, Kernels, Result, Severity
from tricopter_common.params import ActuatorLimits, HomePosition

A = mavlink
E = streams.E
PENDING_TIMEOUT_S = 3.0  # the autopilot's reply, or its next IN_PROGRESS (wall clock)
HEARTBEAT_ID = A.MAVLINK_MSG_ID_HEARTBEAT
STALL_FALLBACK_S = 1.0  # no new simulated time for this long (wall): the clock goes on with wall time
LINK_STATUS_PERIOD_S = 0.1  # the link topic, simulated time
PARAM_LIST_RETRY_S = 1.0  # ask the autopilot for its parameters again until the list is whole (wall)
HELD_MAX = 64  # messages held before ready; further ones are dropped and counted
ESTIMATE_STALE_S = 0.5  # no estimate for this long (wall): the autopilot flies on the truth, show that
# HEARTBEAT goes out at its rate of simulated time, and at least this often in wall time: it is the
# liveness signal, and clients time it out on their wall clock (MAVSDK after 3 s, QGroundControl
# ~3.5 s), also when the simulation runs slower than real time (--speed 0.3, a slow machine)
HEARTBEAT_WALL_S = 1.0
TEXTS_HELD_MAX = 16  # status texts held before ready (the newest)
NOT_READY_TEXT = "not ready when sent: send it again"
SETPOINTS = ("SET_POSITION_TARGET_LOCAL_NED", "SET_POSITION_TARGET_GLOBAL_INT", "SET_ATTITUDE_TARGET")
EXT_VISION = tuple(ext_vision.DECODERS)  # VISION_POSITION_ESTIMATE, ODOMETRY
STREAMED_IN = SETPOINTS + EXT_VISION + ("MANUAL_CONTROL", "FOLLOW_TARGET")  # dropped before ready, not held: resent
GIMBAL_TEXT_EVERY_S = 5.0  # a refused gimbal setpoint's STATUSTEXT, at most this often per sender (wall)
GIMBAL_SETPOINTS = ("GIMBAL_MANAGER_SET_ATTITUDE", "GIMBAL_MANAGER_SET_PITCHYAW", "GIMBAL_MANAGER_SET_MANUAL_CONTROL")
EV_LOG_EVERY_S = 10.0  # a refused external pose is logged at once for a new reason, else this often (wall)
FTP_OP_ACK, FTP_OP_NAK, FTP_ERR_UNKNOWN_COMMAND = 128, 129, 7  # MAVFTP opcodes and error code


LIST_ASK_EVERY_S = 1.0  # a list the autopilot holds and this bridge does not is asked for this often (wall)
STATUSTEXT_LEN = 50  # bytes of text in one STATUSTEXT
TEXT_MAX = 127  # the longest text sent (PX4's): three chunks


def statustext_chunks(text: str) -> list[bytes]:
    """A text as STATUSTEXT's chunks (MAVLink's long-statustext rule): one of up to 50 bytes (sent with
    id 0), else 50-byte chunks and a last shorter one (its NUL padding ends the text: empty after a
    text that ends on a chunk's end). At most TEXT_MAX characters; a receiver joins the bytes."""
    b = text[:TEXT_MAX].encode()
    if len(b) <= STATUSTEXT_LEN:
        return [b]
    return [b[k:k + STATUSTEXT_LEN] for k in range(0, len(b) + 1, STATUSTEXT_LEN)]


class PendingKind(enum.Enum):
    COMMAND = 1  # a COMMAND_LONG/INT: the autopilot's reply becomes its COMMAND_ACK
    PARAM = 2  # a PARAM_SET: the reply carries the value in force
    CALLBACK = 3  # on_reply(result, text): a mission commit, MISSION_SET_CURRENT


@dataclass(frozen=True)
class Requester:
    """Where a reply goes: the address that asked, on its link."""

    link: Link
    addr: Addr

    def send(self, m) -> None:
        self.link.send(m, to=self.addr)


@dataclass
class Pending:
    kind: PendingKind
    deadline: float  # wall clock
    to: Requester | None = None
    mav_cmd: int = 0
    sender: tuple[int, int] = (0, 0)  # MAVLink system, component of the requester
    param_name: str = ""
    forward: commands.Forward | None = None
    on_reply: Callable[[int, str], None] | None = None
    progress_text: str = ""


@dataclass
class Param:
    value: float
    index: int
    count: int
    is_int: bool


@dataclass
class BridgeConfig:
    """What the core needs from the outside. ``links``: the first is the GCS link."""

    vehicle_id: int
    links: Sequence[Link]
    publish: Callable[[topics.Topic, bytes], None]  # a message on a Zenoh topic of this vehicle
    home: HomePosition = field(default_factory=HomePosition)
    limits: ActuatorLimits = field(default_factory=ActuatorLimits)  # SERVO_OUTPUT_RAW's full scale
    wall: Callable[[], float] = time.monotonic  # [s] network timeouts, the stall fallback
    unix: Callable[[], float] = time.time  # [s] SYSTEM_TIME
    signing_key: bytes | None = None  # at start (None: signing off)
    save_key: Callable[[bytes | None], None] | None = None  # store a SETUP_SIGNING key first (raises OSError)
    mirror: Callable[[Any], None] | None = None  # a copy of each HEARTBEAT of mirror_link (health check)
    mirror_link: str = "gcs"
    first_request_id: int = 0
    flight_log_dir: Path | None = None  # the vehicle's ULogs, served by the log protocol (None: none)
    log: logging.Logger = field(default_factory=lambda: logging.getLogger("bridge"))


def f32_bits_of_int(v: int) -> float:
    """An INT32 parameter as PX4 sends it: the integer's bytes in the float field."""
    return struct.unpack("<f", struct.pack("<i", int(v)))[0]


def int_of_f32_bits(f: float) -> int:
    return struct.unpack("<i", struct.pack("<f", f))[0]


def param_name(m) -> str:
    """PARAM_SET / PARAM_REQUEST_READ's param_id as str (pymavlink gives str or bytes)."""
    pid = m.param_id if isinstance(m.param_id, str) else m.param_id.decode(errors="replace")
    return pid.rstrip("\x00")


class Bridge:
    """One vehicle's MAVLink side."""

    def __init__(self, cfg: BridgeConfig) -> None:
        self.cfg = cfg
        self.log = cfg.log
        self.vid = cfg.vehicle_id
        self.sysid = self.vid + 1
        self.links = list(cfg.links)
        self.intervals = {lk.name: streams.default_intervals() for lk in self.links}  # per link: msg id -> [s]
        self.schedules = {lk.name: streams.Schedule() for lk in self.links}
        self.heartbeat_wall = {lk.name: -math.inf for lk in self.links}  # when each link's last one went
        self.link_schedule = streams.Schedule()
        # the vehicle, from Zenoh
        self.y: NDArray[np.float64] | None = None  # the vehicle's state as MAVLink shows it
        self.truth: NDArray[np.float64] | None = None  # the plant's (for SIM_STATE)
        self.u_applied: NDArray[np.float64] | None = None  # the plant's actuator torques (9, N m)
        self.est_wall: float | None = None  # when the autopilot's last estimate came
        self.est: dict | None = None  # the autopilot's last EST_STATUS (fields, and t_s)
        self.est_status_wall = -math.inf
        self.ev_seq = 0
        self.ev_refused: dict[str, int] = {}  # external poses refused, per reason
        self.ev_logged = -math.inf
        self.gimbal_texted: dict[Addr, float] = {}  # a sender of gimbal setpoints -> when it was last told (wall)
        self.target_texted: dict[tuple[str, Addr], float] = {}  # a sender of refused targets -> when told (wall)
        self.t_ns = -1
        self.status: dict | None = None
        self.status_wall = -math.inf
        self.params: dict[str, Param] = {}
        # the clock
        self.clock_sim = 0.0
        self.clock_wall = cfg.wall()
        self.last_t_ns = -1
        self.last_now = 0.0
        # readiness and the GCS
        self.ready = False
        self.held: deque[tuple[Requester, Any]] = deque()
        self.texts_held: deque = deque(maxlen=TEXTS_HELD_MAX)
        self._text_id = 0  # the last long STATUSTEXT's id (1..65535)
        self._replaying = False
        self.gcs_hb_t: float | None = None  # simulated time of the newest GCS heartbeat
        # requests to the autopilot
        self.pending: dict[int, Pending] = {}
        self.next_rid = cfg.first_request_id
        self.param_list_asked = -math.inf
        self.lists_asked = -math.inf  # when a list was last asked of the autopilot (wall)
        # offboard targets (ENU / FLU), what was last sent on change
        self.pos_target_enu: NDArray[np.float64] | None = None
        self.att_target_R: NDArray[np.float64] | None = None
        self.setpoint_texted: dict[tuple[str, Addr, str], float] = {}  # (link, sender, reason) -> when told (wall)
        self.last_text = ""
        self.shown: dict[str, Any] = {}
        self.link_seq = 0
        self.drops = msg.DropCounter(self.log)
        self.counters = {"wrong_target": 0, "non_finite": 0, "unsupported_msg": 0, "setup_signing_refused": 0,
                         "unsupported_frame": 0, "not_ready": 0, "held_dropped": 0, "ev_refused": 0,
                         "gimbal_refused": 0, "bad_force": 0}
        self.missions = MissionServer(
            cfg.home, publish_item=self._publish_mission_item,
            commit=lambda cmd, mid, n, done: self._request(cmd, (mid, n), kind=PendingKind.CALLBACK, on_reply=done),
            statustext=lambda to, sev, text: self.statustext(sev, text, cast(Requester, to)), log=self.log,
            clock=cfg.wall)  # the mission and log servers' reply targets are the Requesters given them
        log_dir = cfg.flight_log_dir
        self.logs = LogServer((lambda: storage.list_logs(log_dir)) if log_dir is not None else list,
                              storage.remove_log,
                              statustext=lambda to, sev, text: self.statustext(sev, text, cast(Requester, to)),
                              log=self.log, clock=cfg.wall)
        self.handlers: dict[str, Callable[[Requester, Any], None]] = {
            "COMMAND_LONG": self.on_command,
            "COMMAND_INT": self.on_command,
            "PARAM_REQUEST_LIST": self.on_param_request_list,
            "PARAM_REQUEST_READ": self.on_param_request_read,
            "PARAM_SET": self.on_param_set,
            "SET_POSITION_TARGET_LOCAL_NED": self.on_position_target,
            "SET_POSITION_TARGET_GLOBAL_INT": self.on_position_target_global,
            "SET_ATTITUDE_TARGET": self.on_attitude_target,
            "TIMESYNC": self.on_timesync,
            "REQUEST_DATA_STREAM": self.on_request_data_stream,
            "MISSION_SET_CURRENT": self.on_mission_set_current,
            "PING": self.on_ping,
            "SETUP_SIGNING": self.on_setup_signing,
            "FILE_TRANSFER_PROTOCOL": self.on_ftp,
            "VISION_POSITION_ESTIMATE": self.on_ext_vision,
            "ODOMETRY": self.on_ext_vision,
            "MANUAL_CONTROL": self.on_manual_control,
            "FOLLOW_TARGET": self.on_follow_target,
            **{name: self.on_gimbal_setpoint for name in GIMBAL_SETPOINTS},
            **self.logs.handlers,
        }
        # held requests that would act on the vehicle: refused once ready (commands: in on_command)
        self.refuse_held: dict[str, Callable[[Requester, Any], None]] = {
            "PARAM_SET": self._refuse_held_param_set,
            "MISSION_COUNT": self._refuse_held_mission,
            "MISSION_CLEAR_ALL": self._refuse_held_mission,
            "MISSION_SET_CURRENT": self._refuse_held_set_current,
            "SETUP_SIGNING": self._refuse_held_setup_signing,  # a late key change would cut the clients off
        }
        self.zenoh_handlers: dict[str, Callable[[bytes], None]] = {
            topics.TELEMETRY.name: self._on_telemetry,
            topics.ESTIMATE.name: self._on_estimate,
            topics.EST_STATUS.name: self._on_est_status,
            topics.STATUS.name: self._on_status,
            topics.PARAM.name: self._on_param,
            topics.REPLY.name: self._on_reply_msg,
            topics.LISTS.name: self._on_list_item,
        }
        self.set_signing_key(cfg.signing_key, persist=False)

    # --- time ----------------------------------------------------------------------------------
    def now(self) -> float:
        """Simulated time [s]; goes on with wall time while the simulation has stalled."""
        w = self.cfg.wall()
        if self.t_ns != self.last_t_ns:
            self.last_t_ns = self.t_ns
            self.clock_sim = self.t_ns * 1e-9
            self.clock_wall = w
            t = self.clock_sim
        elif w - self.clock_wall > STALL_FALLBACK_S:
            t = self.clock_sim + (w - self.clock_wall)
        else:
            t = self.clock_sim
        if t < self.last_now - 1e-9:
            self._time_went_back(t)
        self.last_now = t
        return t

    def _time_went_back(self, t: float) -> None:
        """A restarted plant (time from 0 again), or the end of a stall (the wall-clock fallback ran
        ahead): the schedules were in the old time."""
        for s in self.schedules.values():
            s.reset()
        self.link_schedule.reset()
        if self.gcs_hb_t is not None:
            self.gcs_hb_t = min(self.gcs_hb_t, t)
        self.log.info("simulated time went back to %.3f s (plant restart, or the end of a stall): schedules reset", t)

    def autopilot_silent(self) -> bool:
        """No status from the autopilot for 1.5 s of wall clock (it publishes at >= 2 Hz): gone."""
        return self.cfg.wall() - self.status_wall > streams.SILENT_AFTER_S

    # --- what the encoders see -------------------------------------------------------------------
    def errors_comm(self) -> int:
        """Every message refused (malformed, unverified, wrong target, non-finite, unsigned, not ready)
        and every Zenoh drop."""
        return self.drops.total + sum(self.counters.values()) + sum(lk.rx_refused for lk in self.links)

    def view(self, now: float | None = None) -> streams.View:
        fresh = self.cfg.wall() - self.est_status_wall <= ESTIMATE_STALE_S  # else: on the truth, or it stopped
        return streams.View(self.vid, self.cfg.home, self.now() if now is None else now, self.cfg.unix(), self.y,
                            self.status, self.autopilot_silent(), self.errors_comm(), self.pos_target_enu,
                            self.att_target_R, self.est if fresh else None, self.truth, self.u_applied,
                            self.cfg.limits)

    # --- sending -------------------------------------------------------------------------------
    def broadcast(self, m) -> None:
        """To every peer of every link."""
        for lk in self.links:
            lk.send(m)

    def statustext(self, severity: int, text: str, to: Requester | None = None) -> None:
        """To the requester, or to every peer (held until ready); a text over 50 bytes in chunks."""
        chunks = statustext_chunks(text)
        text_id = 0
        if len(chunks) > 1:
            self._text_id = self._text_id % 0xFFFF + 1
            text_id = self._text_id
        for seq, chunk in enumerate(chunks):
            m = E.statustext_encode(int(severity), chunk, text_id, seq)
            if to is not None:
                to.send(m)
            elif not self.ready:
                self.texts_held.append(m)
            else:
                self.broadcast(m)

    def _ack(self, to: Requester, command: int, result: int, sender: tuple[int, int], progress: int = 0) -> None:
        to.send(E.command_ack_encode(command, int(result), progress, 0, sender[0], sender[1]))

    def send_message(self, to: Requester, msg_id: int, arg: float = 0.0) -> None:
        """One registered message (REQUEST_MESSAGE), to the requester."""
        for m in streams.BY_ID[msg_id].encode(self.view(), arg):
            to.send(m)

    def _send_stream(self, link: Link, stream: streams.Stream, view: streams.View) -> None:
        for m in stream.encode(view, 0.0):
            link.send(m)
            if stream.msg_id == A.MAVLINK_MSG_ID_HEARTBEAT and link.name == self.cfg.mirror_link \
                    and self.cfg.mirror is not None:
                self.cfg.mirror(m)

    def _send_mission_current(self, to: Requester, seq: int | None = None) -> None:
        for m in streams.mission_current(self.view(), seq=seq):
            to.send(m)

    def send_param(self, name: str, to: Requester | None = None) -> None:
        """PARAM_VALUE (integers byte-wise, PX4-style) to the requester, or to every peer."""
        p = self.params.get(name)
        if p is None:
            return
        if p.is_int:
            m = E.param_value_encode(name.encode(), f32_bits_of_int(int(p.value)), A.MAV_PARAM_TYPE_INT32, p.count,
                                     p.index)
        else:
            m = E.param_value_encode(name.encode(), p.value, A.MAV_PARAM_TYPE_REAL32, p.count, p.index)
        if to is not None:
            to.send(m)
        else:
            self.broadcast(m)

    # --- Zenoh out -----------------------------------------------------------------------------
    def _request(self, cmd: Command, params: Sequence[float] = (), name: str = "", kind: PendingKind | None = None,
                 to: Requester | None = None, mav_cmd: int = 0, sender: tuple[int, int] = (0, 0),
                 forward: commands.Forward | None = None, on_reply: Callable[[int, str], None] | None = None) -> int:
        """Send a command to the autopilot; with a kind, its reply is awaited (request id returned)."""
        self.next_rid = (self.next_rid + 1) & 0xFFFFFFFF
        rid = self.next_rid
        p = np.full(7, np.nan)
        p[:len(params)] = params
        self.cfg.publish(topics.COMMAND, msg.encode(msg.Kind.COMMAND, {"request_id": rid, "command": int(cmd),
                                                                      "params": p, "name": name},
                                                    seq=rid, t_ns=0, vehicle=self.vid))
        if kind is not None:
            self.pending[rid] = Pending(kind, self.cfg.wall() + PENDING_TIMEOUT_S, to, mav_cmd, sender, name, forward,
                                        on_reply)
        return rid

    def _publish_mission_item(self, rec: dict) -> None:
        self.cfg.publish(topics.MISSION, msg.encode(msg.Kind.MISSION_ITEM, rec, seq=0, t_ns=0, vehicle=self.vid))

    def _publish_setpoint(self, to: Requester, sp: setpoints.Record | setpoints.Refused) -> None:
        """One SETPOINT for the autopilot; or the refusal, counted (``setpoint_<reason>``, in errors_comm)
        and told to the sender: a STATUSTEXT at most every setpoints.TEXT_EVERY_S (wall) per sender
        and reason, since a client streams its setpoint at 10-50 Hz."""
        if isinstance(sp, setpoints.Refused):
            key = f"setpoint_{sp.key}"
            self.counters[key] = self.counters.get(key, 0) + 1
            w, told = self.cfg.wall(), (to.link.name, to.addr, sp.key)
            if len(self.setpoint_texted) > 256:  # bounded: forget what was told a while ago
                self.setpoint_texted = {k: t for k, t in self.setpoint_texted.items()
                                        if w - t < setpoints.TEXT_EVERY_S}
            if w - self.setpoint_texted.get(told, -math.inf) >= setpoints.TEXT_EVERY_S:
                self.setpoint_texted[told] = w
                self.statustext(A.MAV_SEVERITY_WARNING, sp.text, to)
            return
        mask = msg.SetpointMask(sp["mask"])
        if mask & msg.SetpointMask.TRANSLATION:  # what POSITION_TARGET_LOCAL_NED echoes (None: the reference)
            whole = mask & msg.SetpointMask.POSITION == msg.SetpointMask.POSITION
            self.pos_target_enu = np.array(sp["x_w"]) if whole else None
        if mask & msg.SetpointMask.ROTATION:  # ... and ATTITUDE_TARGET
            self.att_target_R = so3.quat_to_rot(sp["q_wb"]) if mask & msg.SetpointMask.ATTITUDE else None
        self.cfg.publish(topics.SETPOINT, msg.encode(msg.Kind.SETPOINT, sp, seq=0, t_ns=max(self.t_ns, 0),
                                                     vehicle=self.vid))

    def link_status(self, now: float | None = None) -> dict[str, Any]:
        """The fields of the LINK_STATUS the bridge publishes (the autopilot's data-link failsafe reads it)."""
        now = self.now() if now is None else now
        heard = self.gcs_hb_t is not None
        return {"ready": int(self.ready), "gcs_heard": int(heard),
                "gcs_hb_age_s": max(now - cast(float, self.gcs_hb_t), 0.0) if heard else math.inf,
                "peers": min(sum(lk.peers.count() for lk in self.links), 0xFFFF),
                "peers_dropped": min(sum(lk.peers.refused for lk in self.links), 0xFFFF),
                "errors_comm": min(self.errors_comm(), 0xFFFFFFFF)}

    def _publish_link_status(self, now: float) -> None:
        if not self.link_schedule.due(0, LINK_STATUS_PERIOD_S, now):
            return
        self.link_seq += 1
        self.cfg.publish(topics.LINK, msg.encode(msg.Kind.LINK_STATUS, self.link_status(now), seq=self.link_seq,
                                                 t_ns=int(round(now * 1e9)), vehicle=self.vid))

    # --- Zenoh in ------------------------------------------------------------------------------
    def on_zenoh(self, topic_name: str, payload: bytes) -> None:
        """One message from a subscribed topic (telemetry, status, param, reply)."""
        handler = self.zenoh_handlers.get(topic_name)
        if handler is None:
            return self.drops.drop(topic_name, msg.MessageError("unexpected_topic"))
        try:
            handler(payload)
        except msg.MessageError as exc:
            self.drops.drop(topic_name, exc)

    def _on_telemetry(self, b: bytes) -> None:
        """The plant's truth: the vehicle's state unless the autopilot flies on sensors and sends
        its estimate (then the truth is kept for SIM_STATE only)."""
        h = msg.decode_header(b, msg.Kind.STATE)
        f = msg.floats(b, msg.Kind.STATE)
        self.truth = np.array(f[:N_STATE])
        self.u_applied = np.array(f[N_STATE:N_STATE + 9])  # STATE's u_applied follows y
        self.t_ns = h.t_ns
        if self.est_wall is None or self.cfg.wall() - self.est_wall > ESTIMATE_STALE_S:
            self.y = self.truth

    def _on_estimate(self, b: bytes) -> None:
        """The autopilot's state estimate (flying on sensors): what MAVLink's state streams carry, as PX4's."""
        msg.decode_header(b, msg.Kind.STATE)
        self.y = np.array(msg.floats(b, msg.Kind.STATE)[:N_STATE])
        self.est_wall = self.cfg.wall()

    def _on_est_status(self, b: bytes) -> None:
        """The estimator's status (with each estimate): what the estimator streams carry."""
        h, r = msg.decode(b, msg.Kind.EST_STATUS)
        st = {n: (r[n].copy() if getattr(r[n], "shape", ()) else r[n].item())
              for n in cast(tuple[str, ...], r.dtype.names) if n != "pad"}  # a structured dtype: names set
        st["t_s"] = h.t_ns * 1e-9
        self.est = st
        self.est_status_wall = self.cfg.wall()

    def _on_status(self, b: bytes) -> None:
        _, r = msg.decode(b, msg.Kind.STATUS)
        try:
            severity = Severity(int(r["severity"]))
        except ValueError:  # the rest of the status is good: keep it, say the text matters, count it
            severity = Severity.WARNING
            self.drops.drop(topics.STATUS.name, msg.MessageError("bad_severity", f"{int(r['severity'])}"))
        if self.status is None:  # the autopilot is up: ask for its parameters now
            self.param_list_asked = -math.inf
        st = {n: (r[n].copy() if getattr(r[n], "shape", ()) else r[n].item())
              for n in cast(tuple[str, ...], r.dtype.names) if n != "text"}  # a structured dtype: names set
        st["text"] = msg.text(r["text"])
        if st["text"] and st["text"] != self.last_text:
            self.last_text = st["text"]
            self.statustext(severity, st["text"])  # MAV_SEVERITY has Severity's values
        self.status = st
        self.status_wall = self.cfg.wall()
        self.on_status_change(st)

    def _on_param(self, b: bytes) -> None:
        _, r = msg.decode(b, msg.Kind.PARAM)
        if not math.isfinite(float(r["value"])):
            raise msg.MessageError("non_finite", f"parameter {msg.text(r['name'])}")
        self.params[msg.text(r["name"])] = Param(float(r["value"]), int(r["index"]), int(r["count"]), bool(r["ptype"]))

    def _on_list_item(self, b: bytes) -> None:
        """One item of a list the autopilot holds (topics.LISTS): the lists for download are its."""
        _, r = msg.decode(b, msg.Kind.MISSION_ITEM)
        self.missions.on_list_record(r)

    def _ask_lists(self, st: dict) -> None:
        """A list the autopilot holds that this bridge does not (its id in STATUS differs: a bridge
        or an autopilot restarted): ask for it, at most every LIST_ASK_EVERY_S (wall), never during an
        upload (whose commit changes the id on purpose)."""
        want = self.missions.want(st)
        now = self.cfg.wall()
        if want and now - self.lists_asked >= LIST_ASK_EVERY_S:
            self.lists_asked = now
            for mtype in want:
                self._request(Command.LIST_GET, (float(mission.LIST_KIND[mtype]),))

    def _on_reply_msg(self, b: bytes) -> None:
        _, r = msg.decode(b, msg.Kind.REPLY)
        try:
            result = Result(int(r["result"]))
        except ValueError:
            raise msg.MessageError("bad_result", f"{int(r['result'])}") from None
        self.on_reply(int(r["request_id"]), result, msg.text(r["text"]), float(r["value"]))

    def on_status_change(self, st: dict) -> None:
        """What MAVLink sends on change, to every peer: mission progress, the landed state, the mode."""
        prev, self.shown = self.shown, {"reached_n": st["mission_reached_n"], "mode": st["mode"],
                                        "landed": st["landed"],
                                        "mission": (st["mission_seq"], st["mission_state"], st["mission_count"])}
        self.missions.current = max(int(st["mission_seq"]), 0)  # the download marks the vehicle's current item
        self._ask_lists(st)
        if not prev or not self.ready:
            return
        # The status comes at <= 10 Hz: items that finish at once (DO_CHANGE_SPEED, a takeoff or a
        # waypoint followed by one) are several reach events in one status. Items are reached in order,
        # so n events ending at item r are r-n+1..r.
        n = (int(st["mission_reached_n"]) - int(prev["reached_n"])) & 0xFFFF
        last = int(st["mission_reached"])
        reached = range(last - n + 1 if n <= min(last + 1, 16) else last, last + 1) if n and last >= 0 else ()
        view = self.view()
        for lk in self.links:
            for seq in reached:
                lk.send(E.mission_item_reached_encode(seq))
            if self.shown["mission"] != prev["mission"]:
                self._send_stream(lk, streams.BY_NAME["MISSION_CURRENT"], view)
            if st["landed"] != prev["landed"]:  # before the mode: "takeoff complete" is both at once
                self._send_stream(lk, streams.BY_NAME["EXTENDED_SYS_STATE"], view)
            if st["mode"] != prev["mode"]:
                self._send_stream(lk, streams.BY_NAME["CURRENT_MODE"], view)
                self._send_stream(lk, streams.BY_NAME["HEARTBEAT"], view)  # PX4 and ArduPilot send one at once

    def on_reply(self, rid: int, result: Result, text: str, value: float) -> None:
        """The autopilot's answer to a request: IN_PROGRESS (keep waiting), or the final one."""
        p = self.pending.get(rid)
        if p is None:
            return
        if result == Result.IN_PROGRESS:
            return self._progress(p, text, value)
        del self.pending[rid]
        self._finish(p, result, text, value)

    def _progress(self, p: Pending, text: str, value: float) -> None:
        """Forward as COMMAND_ACK IN_PROGRESS (progress 0-100, 255 unknown); wait 3 s more."""
        p.deadline = self.cfg.wall() + PENDING_TIMEOUT_S
        if p.kind is PendingKind.COMMAND and p.to is not None:
            progress = int(value) if math.isfinite(value) and 0 <= value <= 100 else 255
            self._ack(p.to, p.mav_cmd, A.MAV_RESULT_IN_PROGRESS, p.sender, progress)
        if text and text != p.progress_text and p.to is not None:  # why it takes long, once
            p.progress_text = text
            self.statustext(A.MAV_SEVERITY_INFO, text, p.to)

    def _finish(self, p: Pending, result: Result, text: str, value: float,
                severity: int = A.MAV_SEVERITY_WARNING) -> None:
        if p.kind is PendingKind.CALLBACK:
            if p.on_reply is not None:
                p.on_reply(int(result), text)
            return
        if p.kind is PendingKind.PARAM:
            if p.param_name in self.params and math.isfinite(value):
                # the reply carries the value now in force; the PARAM message may come after it
                self.params[p.param_name].value = value
            self.send_param(p.param_name)  # the parameter protocol: PARAM_VALUE to everyone, also when refused
            if result != Result.ACCEPTED and p.to is not None:
                self.statustext(severity, f"param {p.param_name}: {text}", p.to)
            return
        fwd = p.forward
        acked = A.MAV_RESULT_FAILED if fwd is not None and fwd.failed_if_denied and result == Result.DENIED \
            else int(result)
        if p.to is None:
            return
        self._ack(p.to, p.mav_cmd, acked, p.sender)
        set_current = fwd is not None and fwd.mission_current is not None
        if result != Result.ACCEPTED and (text or set_current):
            self.statustext(severity, text or "set current refused", p.to)
        if set_current:  # emitted whether or not the item changed (the spec); refused: what is current still
            assert fwd is not None and fwd.mission_current is not None  # set_current
            if result == Result.ACCEPTED:  # a download right after it marks it, before the next status says so
                self.missions.current = fwd.mission_current
            self._send_mission_current(p.to, fwd.mission_current if result == Result.ACCEPTED else None)

    def _expire_pending(self) -> None:
        now = self.cfg.wall()
        for rid, p in list(self.pending.items()):
            if now > p.deadline:
                del self.pending[rid]
                self._finish(p, Result.FAILED, "autopilot did not answer", math.nan, A.MAV_SEVERITY_ERROR)

    # --- MAVLink in ----------------------------------------------------------------------------
    def handle(self, link: Link, m, addr: Addr) -> None:
        """One verified message that came from addr on link (Link.receive dropped the rest)."""
        to = Requester(link, addr)
        t = m.get_type()
        if t == "HEARTBEAT":
            if m.type == A.MAV_TYPE_GCS:
                self.gcs_hb_t = self.now()
            return
        if not self.ready:
            if t in STREAMED_IN:  # no vehicle state to use them on yet; a stream resends them anyway
                self.counters["not_ready"] += 1
            elif len(self.held) >= HELD_MAX:
                self.counters["held_dropped"] += 1
            else:
                self.held.append((to, m))
            return
        self._dispatch(to, m)

    def _dispatch(self, to: Requester, m) -> None:
        try:
            if not self.for_us(m):
                return
            t = m.get_type()
            if self._replaying and t in self.refuse_held:
                return self.refuse_held[t](to, m)
            handler = self.handlers.get(t)
            if handler is not None:
                return handler(to, m)
            if not self.missions.handle(to, m):
                self.counters["unsupported_msg"] += 1
        except Exception as exc:  # a message we cannot handle must never stop the bridge
            self.counters["unsupported_msg"] += 1
            self.log.warning("error handling %s: %s", m.get_type(), exc, exc_info=True)

    def for_us(self, m) -> bool:
        ts = getattr(m, "target_system", None)
        tc = getattr(m, "target_component", None)
        if ts not in (None, 0, self.sysid) or tc not in (None, 0, 1):
            self.counters["wrong_target"] += 1
            return False
        return True

    def on_command(self, to: Requester, m) -> None:
        st = self.status
        ctx = commands.Context(self.cfg.home, int(st["mission_seq"]) if st else -1, m.get_type() == "COMMAND_INT")
        out = commands.handle(ctx, m.command, commands.params_of(m))
        sender = (m.get_srcSystem(), m.get_srcComponent())
        if isinstance(out, commands.Forward):
            if not self._replaying:
                self._request(out.command, out.params, kind=PendingKind.COMMAND, to=to, mav_cmd=m.command,
                              sender=sender, forward=out)
                return
            out = commands.Ack(A.MAV_RESULT_TEMPORARILY_REJECTED, NOT_READY_TEXT)
        if out.interval is not None:
            mid, interval_s = out.interval
            self.intervals[to.link.name][mid] = interval_s
            self.schedules[to.link.name].reset(mid)
        for mid, arg in out.messages:
            self.send_message(to, mid, arg)
        if out.text:
            self.statustext(A.MAV_SEVERITY_WARNING, out.text, to)
        self._ack(to, m.command, out.result, sender)

    def on_param_request_list(self, to: Requester, _m) -> None:
        self.log.info("PARAM_REQUEST_LIST from %s:%d: sending %d parameters", *to.addr, len(self.params))
        for name in sorted(self.params, key=lambda n: self.params[n].index):
            self.send_param(name, to)

    def on_param_request_read(self, to: Requester, m) -> None:
        if m.param_index >= 0:
            name = next((n for n, p in self.params.items() if p.index == m.param_index), "")
            what = f"index {m.param_index}"
        else:
            name = what = param_name(m)
        if name not in self.params:
            return self.statustext(A.MAV_SEVERITY_WARNING, f"unknown parameter {what}", to)
        self.send_param(name, to)

    def on_param_set(self, to: Requester, m) -> None:
        name = param_name(m)
        p = self.params.get(name)
        if p is None:
            return self.statustext(A.MAV_SEVERITY_WARNING, f"unknown parameter {name}", to)
        value = float(int_of_f32_bits(m.param_value)) if (p.is_int and m.param_type == A.MAV_PARAM_TYPE_INT32) \
            else float(m.param_value)
        if not math.isfinite(value):
            self.counters["non_finite"] += 1
            self.statustext(A.MAV_SEVERITY_WARNING, f"param {name}: not finite", to)
            return self.send_param(name, to)
        self._request(Command.PARAM_SET, (value,), name=name, kind=PendingKind.PARAM, to=to)

    def on_position_target(self, to: Requester, m) -> None:
        """SET_POSITION_TARGET_LOCAL_NED: one translation SETPOINT by itself (gcs_bridge/setpoints.py)."""
        self._publish_setpoint(to, setpoints.position_target_local(m, setpoints.Vehicle.of_state(self.y)))

    def on_position_target_global(self, to: Requester, m) -> None:
        """SET_POSITION_TARGET_GLOBAL_INT: one translation SETPOINT, about this vehicle's home."""
        self._publish_setpoint(to, setpoints.position_target_global(m, self.cfg.home))

    def on_attitude_target(self, to: Requester, m) -> None:
        """SET_ATTITUDE_TARGET: one rotation SETPOINT by itself (attitude or body rates, with a thrust
        or a body force: docs/mavlink.md "Force + attitude"); the autopilot pairs it with a fresh
        translation setpoint."""
        self._publish_setpoint(to, setpoints.attitude_target(m))

    def on_ext_vision(self, _to: Requester, m) -> None:
        """VISION_POSITION_ESTIMATE or ODOMETRY from a motion-capture bridge: checked, converted
        (gcs_bridge/ext_vision.py) and published for the autopilot's estimator; a refused one is
        counted (errors_comm) and logged, never acted on."""
        try:
            pose = ext_vision.DECODERS[m.get_type()](m, self.now())
        except ext_vision.EvRefused as exc:
            return self._ev_refused(m, exc)
        self.ev_seq += 1
        self.cfg.publish(topics.EXT_VISION, msg.encode(msg.Kind.EXT_VISION, pose.record(), seq=self.ev_seq,
                                                       t_ns=int(round(pose.t_capture_s * 1e9)), vehicle=self.vid))

    def on_gimbal_setpoint(self, to: Requester, m) -> None:
        """GIMBAL_MANAGER_SET_*: ignored, as the gimbal protocol says of a client not in control
        (the autopilot is: GIMBAL_MANAGER_STATUS), and counted; the sender is told why with a
        STATUSTEXT, at most every GIMBAL_TEXT_EVERY_S (QGroundControl repeats its setpoint)."""
        self.counters["gimbal_refused"] += 1
        w = self.cfg.wall()
        if len(self.gimbal_texted) > 64:  # bounded: forget the senders not told for a while
            self.gimbal_texted = {a: t for a, t in self.gimbal_texted.items() if w - t <= GIMBAL_TEXT_EVERY_S}
        if w - self.gimbal_texted.get(to.addr, -math.inf) > GIMBAL_TEXT_EVERY_S:
            self.gimbal_texted[to.addr] = w
            dev = int(m.gimbal_device_id)
            self.statustext(A.MAV_SEVERITY_WARNING,
                            commands.GIMBAL_NOT_POINTABLE.format(dev if 1 <= dev <= 3 else "1-3"), to)

    def _ev_refused(self, m, exc: ext_vision.EvRefused) -> None:
        self.counters["ev_refused"] += 1
        n = self.ev_refused.get(exc.reason, 0) + 1
        self.ev_refused[exc.reason] = n
        w = self.cfg.wall()
        if n == 1 or w - self.ev_logged > EV_LOG_EVERY_S:  # a 50 Hz stream of bad poses must not flood the log
            self.ev_logged = w
            self.log.warning("external vision refused (%s from %d/%d): %s; refused so far %s", m.get_type(),
                             m.get_srcSystem(), m.get_srcComponent(), exc, self.ev_refused)

    def on_manual_control(self, to: Requester, m) -> None:
        """MANUAL_CONTROL: the sticks, normalised as PX4 (gcs_bridge/sticks.py), each one published on
        the manual topic (10-50 Hz). One for another system is counted (wrong_target); one held until
        ready is stale by then: dropped and counted (not_ready)."""
        if not sticks.addressed_to(m, self.sysid):
            self.counters["wrong_target"] += 1
            return
        if self._replaying:
            self.counters["not_ready"] += 1
            return
        rec = sticks.manual(m, self.links.index(to.link))
        self.cfg.publish(topics.MANUAL, msg.encode(msg.Kind.MANUAL, rec, seq=0, t_ns=max(self.t_ns, 0),
                                                   vehicle=self.vid))

    def on_follow_target(self, to: Requester, m) -> None:
        """FOLLOW_TARGET: the target to follow, world ENU (gcs_bridge/sticks.py), on the target topic. A
        refused one is counted (``target_<reason>``, in errors_comm) and its sender told, at most every
        sticks.TEXT_EVERY_S (wall) per sender: a follow-me client sends 1-10 Hz. One held until ready is
        stale: dropped (not_ready)."""
        if self._replaying:
            self.counters["not_ready"] += 1
            return
        tg = sticks.target(m, self.cfg.home)
        if isinstance(tg, sticks.Refused):
            key = f"target_{tg.key}"
            self.counters[key] = self.counters.get(key, 0) + 1
            w, told = self.cfg.wall(), (to.link.name, to.addr)
            if len(self.target_texted) > 64:  # bounded: forget the senders not told for a while
                self.target_texted = {k: t for k, t in self.target_texted.items() if w - t < sticks.TEXT_EVERY_S}
            if w - self.target_texted.get(told, -math.inf) >= sticks.TEXT_EVERY_S:
                self.target_texted[told] = w
                self.statustext(A.MAV_SEVERITY_WARNING, tg.text, to)
            return
        self.cfg.publish(topics.TARGET, msg.encode(msg.Kind.TARGET, tg, seq=0, t_ns=max(self.t_ns, 0),
                                                   vehicle=self.vid))

    def on_timesync(self, to: Requester, m) -> None:
        if m.tc1 == 0:  # a request: our time [ns] and the sender's back
            to.send(E.timesync_encode(int(self.now() * 1e9), m.ts1))

    def on_request_data_stream(self, to: Requester, m) -> None:
        intervals, schedule = self.intervals[to.link.name], self.schedules[to.link.name]
        for name in streams.DATA_STREAMS.get(m.req_stream_id, ()):
            mid = streams.BY_NAME[name].msg_id
            if m.start_stop and m.req_message_rate > 0:
                intervals[mid] = max(1.0 / m.req_message_rate, 1.0 / streams.MAX_RATE_HZ)
            elif not m.start_stop:
                intervals[mid] = math.inf
            schedule.reset(mid)

    def on_mission_set_current(self, to: Requester, m) -> None:
        """Deprecated for MAV_CMD_DO_SET_MISSION_CURRENT, still sent by GCSs."""
        seq = int(m.seq)

        def done(result: int, text: str) -> None:
            if result != Result.ACCEPTED:
                self.statustext(A.MAV_SEVERITY_WARNING, text or "set current refused", to)
                return self._send_mission_current(to)  # says what is current still
            self.missions.current = seq  # a download right after it marks it, before the next status says so
            self._send_mission_current(to, seq)  # emitted whether or not the item changed (the spec)
        self._request(Command.MISSION_CURRENT, (float(seq),), kind=PendingKind.CALLBACK, on_reply=done)

    def on_ping(self, to: Requester, m) -> None:
        if m.target_system == 0 and m.target_component == 0:  # a request (an answer is addressed to someone)
            to.send(E.ping_encode(m.time_usec, m.seq, m.get_srcSystem(), m.get_srcComponent()))

    def on_ftp(self, to: Requester, m) -> None:
        """No MAVFTP server: NAK every request at once (ERR_UnknownCommand), so a client that tries FTP
        first (MAVProxy fetches @PARAM/param.pck) falls back to the parameter protocol without waiting
        for its timeout. The reply header echoes the session, names the request opcode and has seq + 1."""
        req = bytes(m.payload[:12]).ljust(12, b"\0")
        seq, session, opcode = struct.unpack_from("<HBB", req)
        if opcode in (FTP_OP_ACK, FTP_OP_NAK):  # a reply, not a request
            return
        payload = struct.pack("<HBBBBBBI", (seq + 1) & 0xFFFF, session, FTP_OP_NAK, 1, opcode, 0, 0, 0) \
            + bytes([FTP_ERR_UNKNOWN_COMMAND])
        to.send(E.file_transfer_protocol_encode(0, m.get_srcSystem(), m.get_srcComponent(),
                                                list(payload.ljust(251, b"\0"))))

    # --- held requests that would act: refused once ready ---------------------------------------
    def _refuse_held_param_set(self, to: Requester, m) -> None:
        self.statustext(A.MAV_SEVERITY_WARNING, NOT_READY_TEXT, to)
        self.send_param(param_name(m), to)  # the value in force

    def _refuse_held_mission(self, to: Requester, m) -> None:
        self.statustext(A.MAV_SEVERITY_WARNING, NOT_READY_TEXT, to)
        to.send(E.mission_ack_encode(m.get_srcSystem(), m.get_srcComponent(), A.MAV_MISSION_DENIED,
                                     getattr(m, "mission_type", A.MAV_MISSION_TYPE_MISSION)))

    def _refuse_held_set_current(self, to: Requester, _m) -> None:
        self.statustext(A.MAV_SEVERITY_WARNING, NOT_READY_TEXT, to)
        self._send_mission_current(to)

    def _refuse_held_setup_signing(self, to: Requester, _m) -> None:
        self.statustext(A.MAV_SEVERITY_WARNING, NOT_READY_TEXT, to)

    # --- signing -------------------------------------------------------------------------------
    def set_signing_key(self, key: bytes | None, persist: bool = True) -> None:
        """Sign every link with the key and drop what is not signed with it (None: signing off).
        The key is stored first: a key that cannot be stored is not taken (raises OSError)."""
        if persist and self.cfg.save_key is not None:
            self.cfg.save_key(key)
        for i, lk in enumerate(self.links):
            lk.set_signing(key, link_id=i)
        self.log.info("MAVLink signing %s", "on" if key else "off")

    def on_setup_signing(self, to: Requester, m) -> None:
        """A new key (all zeros: signing off), only on a trusted link; refused and counted elsewhere."""
        if not to.link.trusted:
            self.counters["setup_signing_refused"] += 1
            self.log.warning("SETUP_SIGNING on the untrusted %s link refused", to.link.name)
            return self.statustext(A.MAV_SEVERITY_WARNING, "SETUP_SIGNING refused: link not trusted", to)
        key = bytes(m.secret_key)
        try:
            self.set_signing_key(None if not any(key) else key)
        except OSError as exc:
            self.log.error("SETUP_SIGNING: key not stored (%s): key unchanged", exc)
            return self.statustext(A.MAV_SEVERITY_ERROR, "SETUP_SIGNING failed: key file not written", to)
        if any(key) and int(m.initial_timestamp) < 1 << 48:  # the sender's initial timestamp, if ahead of ours
            for lk in self.links:
                lk.mav.signing.timestamp = max(lk.mav.signing.timestamp, int(m.initial_timestamp))
        self.statustext(A.MAV_SEVERITY_NOTICE, f"signing {'off' if not any(key) else 'on'}")

    # --- periodic ------------------------------------------------------------------------------
    def params_complete(self) -> bool:
        count = max((p.count for p in self.params.values()), default=0)
        return count > 0 and len(self.params) >= count

    def vehicle_ready(self) -> bool:
        """An autopilot that can answer states on the ground (Kernels.HOLD) and says it has them, a plant
        state, the whole parameter list. (A status older than the plant would make the first HEARTBEAT
        CRITICAL: "no state".)"""
        st = self.status
        return (st is not None and bool(st["kernels"] & Kernels.HOLD) and st["state_age_s"] <= streams.STATE_STALE_S
                and self.y is not None and self.params_complete())

    def _refresh_params(self) -> None:
        """Ask the autopilot for its parameter list until it has arrived (it may start later)."""
        if self.params_complete():
            return
        w = self.cfg.wall()
        if w - self.param_list_asked > PARAM_LIST_RETRY_S:
            self.param_list_asked = w
            self._request(Command.PARAM_LIST)

    def _become_ready(self) -> None:
        self.ready = True
        self.log.info("vehicle ready (%d parameters): heart-beating; %d held messages", len(self.params),
                      len(self.held))
        self._streams()  # the HEARTBEAT first
        for m in self.texts_held:
            self.broadcast(m)
        self.texts_held.clear()
        self._replaying = True
        try:
            while self.held:
                self._dispatch(*self.held.popleft())
        finally:
            self._replaying = False

    def _streams(self) -> None:
        now, wall = self.now(), self.cfg.wall()
        view = None
        for lk in self.links:
            intervals, schedule = self.intervals[lk.name], self.schedules[lk.name]
            for s in streams.STREAMED:
                if s.msg_id == HEARTBEAT_ID:  # its own fixed rate: no request changes it (commands.py)
                    due = schedule.due(s.msg_id, s.default_interval_s, now)
                    if not due and wall - self.heartbeat_wall[lk.name] >= HEARTBEAT_WALL_S:
                        due = True  # the wall-clock floor; the simulated schedule starts again from here
                        schedule.next_due[s.msg_id] = now + s.default_interval_s
                    if due:
                        self.heartbeat_wall[lk.name] = wall
                else:
                    due = schedule.due(s.msg_id, intervals[s.msg_id], now)
                if due:
                    view = view or self.view(now)
                    self._send_stream(lk, s, view)

    def tick(self) -> None:
        """Everything periodic: request deadlines, the mission protocol, readiness, streams, the link status."""
        self._expire_pending()
        sp = self.params.get("SP_POS_MAX")
        self.missions.pos_max_m = sp.value if sp is not None else math.inf
        self.missions.tick()
        self.logs.tick()
        self._refresh_params()
        if not self.ready and self.vehicle_ready():
            self._become_ready()
        elif self.ready:
            self._streams()
        self._publish_link_status(self.now())
