"""`tricopter-bridge`: MAVLink 2 (common dialect) to ground stations and APIs, Zenoh to the vehicle.

The only code that imports pymavlink. Its own process, so MAVLink parsing never takes time from
the autopilot's 1 kHz loop and a crashed link never takes the controller down.

Links (PX4 SITL conventions): the GCS link sends to UDP 14550 (host configurable) from local
port 18570+N; the API/offboard link sends to 14540+N from local port 14580+N. Each answers
whoever talks to it. Vehicle N is MAVLink system N+1, component 1.

Every timer (streams, heartbeats, link-loss failsafe) runs on simulated time from the vehicle's
telemetry, so --speed 10 changes nothing; when the simulation stalls (no plant), the clock falls
back to wall time so the vehicle keeps heart-beating and can report the failure.
"""

from __future__ import annotations

import argparse
import hashlib
import math
import queue
import select
import socket
import struct
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
# 'development' is the common dialect plus the messages not yet moved into it (AVAILABLE_MODES,
# CURRENT_MODE); on the wire the common messages are identical.
from pymavlink.dialects.v20 import development as mavlink

from gcs_bridge import ned, signing
from gcs_bridge.mission import MissionServer
from gcs_bridge.px4_modes import AVAILABLE, STD_NON_STANDARD, custom_mode, from_px4, from_standard, standard_mode
from tricopter_common import messages as msg
from tricopter_common import so3, topics
from tricopter_common.messages import Command, FlightMode, LandedState, Result
from tricopter_common.params import HomePosition
from tricopter_common.runtime import StopFlag, setup_logging
from tricopter_common.transport import add_zenoh_args, options_from_args

CAPABILITIES = (mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
                | mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
                | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2)
# default stream rates [Hz] (PX4-like; the plant's telemetry is 50 Hz)
DEFAULT_RATES = {
    "HEARTBEAT": 1.0, "SYS_STATUS": 1.0, "EXTENDED_SYS_STATE": 2.0, "ATTITUDE": 20.0, "ATTITUDE_QUATERNION": 20.0,
    "LOCAL_POSITION_NED": 20.0, "GLOBAL_POSITION_INT": 10.0, "HOME_POSITION": 0.5, "GPS_RAW_INT": 5.0,
    "BATTERY_STATUS": 1.0, "VFR_HUD": 4.0, "POSITION_TARGET_LOCAL_NED": 10.0, "ATTITUDE_TARGET": 10.0,
    "SYSTEM_TIME": 1.0, "MISSION_CURRENT": 1.0, "CURRENT_MODE": 1.0, "AVAILABLE_MODES_MONITOR": 0.2,
}
MSG_ID = {name: getattr(mavlink, f"MAVLINK_MSG_ID_{name}") for name in DEFAULT_RATES}
MSG_ID["AUTOPILOT_VERSION"] = mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION
MSG_ID["AVAILABLE_MODES"] = mavlink.MAVLINK_MSG_ID_AVAILABLE_MODES
# PROTOCOL_VERSION (300) is in the MAVLink spec but in no pymavlink 2.4.50 dialect; QGroundControl
# asks for it and falls back to MAVLink 1 without it, so it is framed by hand (raw_v2_frame).
MSG_ID["PROTOCOL_VERSION"] = 300
PROTOCOL_VERSION_CRC_EXTRA = 217
ID_NAME = {v: k for k, v in MSG_ID.items()}
# REQUEST_DATA_STREAM groups (legacy) -> messages
DATA_STREAMS = {
    mavlink.MAV_DATA_STREAM_EXTENDED_STATUS: ("SYS_STATUS", "EXTENDED_SYS_STATE", "GPS_RAW_INT", "BATTERY_STATUS"),
    mavlink.MAV_DATA_STREAM_POSITION: ("LOCAL_POSITION_NED", "GLOBAL_POSITION_INT"),
    mavlink.MAV_DATA_STREAM_EXTRA1: ("ATTITUDE", "ATTITUDE_QUATERNION"),
    mavlink.MAV_DATA_STREAM_EXTRA2: ("VFR_HUD",),
    mavlink.MAV_DATA_STREAM_EXTRA3: ("SYSTEM_TIME",),
}
DATA_STREAMS[mavlink.MAV_DATA_STREAM_ALL] = tuple(n for v in DATA_STREAMS.values() for n in v)
FORCE_MAGIC = 21196  # COMPONENT_ARM_DISARM param2: force
GCS_TYPES = {mavlink.MAV_TYPE_GCS}
FTP_OP_ACK, FTP_OP_NAK, FTP_ERR_UNKNOWN_COMMAND = 128, 129, 7  # MAVFTP opcodes and error code


def raw_v2_frame(link_mav, msg_id: int, crc_extra: int, payload: bytes) -> bytes:
    """A MAVLink 2 frame for a message pymavlink does not know; signed when the link signs (a
    signature-checking client such as QGroundControl or MAVSDK would drop it unsigned)."""
    p = payload.rstrip(b"\0") or b"\0"  # MAVLink 2 drops trailing zero bytes
    seq = link_mav.seq
    link_mav.seq = (seq + 1) % 256
    sg = link_mav.signing
    signed = bool(sg.sign_outgoing and sg.secret_key)
    hdr = struct.pack("<BBBBBBBHB", 0xFD, len(p), mavlink.MAVLINK_IFLAG_SIGNED if signed else 0, 0, seq,
                      link_mav.srcSystem, link_mav.srcComponent, msg_id & 0xFFFF, msg_id >> 16)
    crc = mavlink.x25crc(hdr[1:] + p)
    crc.accumulate(bytes([crc_extra]))
    frame = hdr + p + struct.pack("<H", crc.crc)
    if signed:  # link id, 48-bit timestamp, then the first 6 bytes of SHA-256(key + all before)
        frame += struct.pack("<BQ", sg.link_id, sg.timestamp)[:7]
        frame += hashlib.sha256(sg.secret_key + frame).digest()[:6]
        sg.timestamp += 1
    return frame


class Tlog:
    """QGroundControl / mavlogdump .tlog: per packet, a big-endian uint64 of Unix microseconds, then
    the raw MAVLink bytes. Every message in and out of every link."""

    def __init__(self, path: str | None) -> None:
        self.fh = open(path, "ab") if path else None

    def write(self, data: bytes) -> None:
        if self.fh:
            self.fh.write(struct.pack(">Q", int(time.time() * 1e6)) + data)

    def close(self) -> None:
        if self.fh:
            self.fh.close()


class Link:
    """One UDP MAVLink endpoint: a bound socket, a default remote, its own stream intervals."""

    def __init__(self, name: str, bind: tuple[str, int], remote: tuple[str, int], sysid: int, tlog: Tlog,
                 trusted: bool = False) -> None:
        self.name = name
        self.trusted = trusted  # may change the signing key (SETUP_SIGNING)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.sock.bind(bind)
        self.sock.setblocking(False)
        self.remote = remote
        self.mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1)
        self.parser = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1)
        self.parser.robust_parsing = True
        self.tlog = tlog
        self.interval = {MSG_ID[n]: 1.0 / r for n, r in DEFAULT_RATES.items()}
        self.next_due: dict[int, float] = {}
        self.last_gcs_hb: float | None = None  # simulated time of the last GCS heartbeat heard
        self.rx_bad = 0

    def send(self, m) -> None:
        if self.mav.signing.sign_outgoing:
            signing.refresh_timestamp(self.mav)
        self.send_bytes(m.pack(self.mav))

    @property
    def rx_unsigned(self) -> int:
        """Messages dropped for signing (unsigned, badly signed, replayed) since start, over every key."""
        return signing.rejected(self.parser)

    def send_bytes(self, b: bytes) -> None:
        self.tlog.write(b)
        try:
            self.sock.sendto(b, self.remote)
        except OSError:
            pass  # nobody listening yet (ICMP unreachable): UDP, keep going

    def receive(self) -> list:
        out = []
        for _ in range(256):
            try:
                data, addr = self.sock.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                break
            self.tlog.write(data)
            try:
                msgs = self.parser.parse_buffer(data) or []
            except Exception:  # pymavlink raises several types on garbage; never let it kill us
                self.rx_bad += 1
                msgs = []
            if self.parser.buf_len():  # a truncated frame: a datagram is whole, so drop the rest
                self.rx_bad += 1       # rather than let it swallow the start of the next datagram
                self.parser.buf, self.parser.buf_index = bytearray(), 0
                self.parser.expected_length = mavlink.HEADER_LEN_V1 + 2
            accepted = False
            for m in msgs:
                if m.get_type() == "BAD_DATA":
                    if "signature" not in str(getattr(m, "reason", "")):  # those are counted by signing
                        self.rx_bad += 1
                else:
                    out.append(m)
                    accepted = True
            if accepted:  # answer whoever talks to us: never garbage, nor (signing on) an unsigned sender
                self.remote = addr
        return out


@dataclass
class Pending:
    link: Link
    command: int
    sender: tuple[int, int]
    deadline: float
    kind: str = "command"  # or "param", or "callback" (on_reply(result, text))
    param_name: str = ""
    on_reply: object = None


@dataclass
class Vehicle:
    """What the bridge knows of the vehicle, from Zenoh."""

    y: np.ndarray | None = None
    t_ns: int = -1
    status: dict | None = None
    params: dict[str, tuple[float, int, int, bool]] = field(default_factory=dict)  # name -> (value, index, count, is_int)
    texts: "queue.SimpleQueue[tuple[int, str]]" = field(default_factory=queue.SimpleQueue)


def f32_bits_of_int(v: int) -> float:
    return struct.unpack("<f", struct.pack("<i", int(v)))[0]


def int_of_f32_bits(f: float) -> int:
    return struct.unpack("<i", struct.pack("<f", f))[0]


class Bridge:
    def __init__(self, args: argparse.Namespace, log) -> None:
        import zenoh

        self.args = args
        self.log = log
        self.vid = args.vehicle_id
        self.sysid = self.vid + 1
        self.home = HomePosition(*args.home) if args.home else HomePosition()
        self.tlog = Tlog(args.tlog)
        trusted = set(args.trusted_link or ())
        self.links = [
            Link("gcs", ("0.0.0.0" if args.gcs_host != "127.0.0.1" else "127.0.0.1", args.gcs_local_port + self.vid),
                 (args.gcs_host, args.gcs_port), self.sysid, self.tlog, "gcs" in trusted),
            Link("api", ("0.0.0.0" if args.api_host != "127.0.0.1" else "127.0.0.1", args.api_local_port + self.vid),
                 (args.api_host, args.api_port + self.vid), self.sysid, self.tlog, "api" in trusted),
        ]
        self.status_wall = -math.inf
        self.mirror = None
        if args.heartbeat_mirror:
            host, _, port = args.heartbeat_mirror.rpartition(":")
            if not port.isdigit() or not host:
                raise OSError(f"--heartbeat-mirror: expected HOST:PORT, got {args.heartbeat_mirror!r}")
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            sock.setblocking(False)
            self.mirror = (sock, mavlink.MAVLink(None, srcSystem=self.sysid, srcComponent=1), (host, int(port)))
        self.key_file = args.signing_key_file
        self.set_signing_key(signing.load_key(self.key_file) if self.key_file else None, persist=False)
        self.session = zenoh.open(options_from_args(args, self.vid, "bridge").build())
        self.pub_cmd = self.session.declare_publisher(topics.COMMAND.key(self.vid))
        self.pub_sp = self.session.declare_publisher(topics.SETPOINT.key(self.vid))
        self.pub_mission = self.session.declare_publisher(topics.MISSION.key(self.vid))
        self.missions = MissionServer(
            self.home, publish_item=lambda rec: self.pub_mission.put(msg.encode(msg.Kind.MISSION_ITEM, rec, seq=0, t_ns=0,
                                                                                 vehicle=self.vid)),
            commit=lambda mid, n, done: self._request(Command.MISSION_SET, [mid, n], kind="callback",
                                                      on_reply=done),
            statustext=lambda link, sev, text: self.statustext(sev, text, link), log=log)
        self.events: queue.SimpleQueue = queue.SimpleQueue()
        s = self.session
        self.subs = [s.declare_subscriber(t.key(self.vid), (lambda name: lambda smp: self.events.put((name, smp.payload.to_bytes())))(t.name))
                     for t in (topics.TELEMETRY, topics.STATUS, topics.REPLY, topics.PARAM)]
        self.v = Vehicle()
        self.pending: dict[int, Pending] = {}
        self.next_rid = (int(time.time()) % 100000) * 1000
        self.drops = msg.DropCounter(log)
        self.counters = {"wrong_target": 0, "non_finite": 0, "unsupported_msg": 0, "setup_signing_refused": 0}
        self.shown: dict[str, object] = {}  # what was last sent on change (mission progress, mode)
        self.clock_sim = 0.0
        self.clock_wall = time.monotonic()
        self.last_t_ns = -1
        self.boot_wall = time.monotonic()
        self.pos_target_enu: np.ndarray | None = None
        self.att_target_R: np.ndarray | None = None
        self.att_target_t = -math.inf
        self.last_text = ""
        self.dl_failsafe = False
        self.param_list_asked = -math.inf

    # --- time ------------------------------------------------------------------------------
    def now(self) -> float:
        """Simulated time [s]; advances with wall time while the simulation has stalled."""
        w = time.monotonic()
        if self.v.t_ns != self.last_t_ns:
            if self.v.t_ns < self.last_t_ns:  # the plant restarted: the schedules were in its old time
                t = self.v.t_ns * 1e-9
                for lk in self.links:
                    lk.next_due.clear()
                    if lk.last_gcs_hb is not None:
                        lk.last_gcs_hb = t
                self.att_target_t = -math.inf
                self.log.info("simulated time went back to %.3f s (plant restart): schedules reset", t)
            self.last_t_ns = self.v.t_ns
            self.clock_sim = self.v.t_ns * 1e-9
            self.clock_wall = w
        elif w - self.clock_wall > 1.0:
            return self.clock_sim + (w - self.clock_wall)
        return self.clock_sim

    # --- Zenoh side ------------------------------------------------------------------------
    def _request(self, cmd: Command, params=(), name: str = "", kind: str = "command", link: Link | None = None,
                 mav_cmd: int = 0, sender=(0, 0), on_reply=None) -> int:
        self.next_rid += 1
        rid = self.next_rid
        p = np.full(7, np.nan)
        p[:len(params)] = params
        self.pub_cmd.put(msg.encode(msg.Kind.COMMAND, {"request_id": rid, "command": int(cmd), "params": p, "name": name},
                                    seq=rid, t_ns=0, vehicle=self.vid))
        if link is not None or on_reply is not None:
            self.pending[rid] = Pending(link, mav_cmd, sender, time.monotonic() + 3.0, kind, name, on_reply)
        return rid

    def set_signing_key(self, key: bytes | None, persist: bool = True) -> None:
        """Sign every link with the key and drop what is not signed with it (None: signing off).
        The key file is written first: a key that cannot be stored is not taken (raises OSError)."""
        if persist and self.key_file:
            signing.save_key(self.key_file, key)
        for i, lk in enumerate(self.links):
            signing.configure(lk.mav, lk.parser, key, link_id=i)
        self.log.info("MAVLink signing %s", "on" if key else "off")

    def handle_zenoh(self, name: str, b: bytes) -> None:
        try:
            if name == "telemetry":
                h = msg.decode_header(b, msg.Kind.STATE)
                self.v.y = np.array(msg.floats(b, msg.Kind.STATE)[:34])
                self.v.t_ns = h.t_ns
            elif name == "status":
                _, r = msg.decode(b, msg.Kind.STATUS)
                if self.v.status is None:  # the autopilot is up: ask for its parameters now
                    self.param_list_asked = -math.inf
                st = {n: (r[n].copy() if getattr(r[n], "shape", ()) else r[n].item()) for n in r.dtype.names if n != "text"}
                st["text"] = msg.text(r["text"])
                if st["text"] and st["text"] != self.last_text:
                    self.last_text = st["text"]
                    sev = mavlink.MAV_SEVERITY_WARNING if ("refused" in st["text"] or "failsafe" in st["text"]
                                                           or "rejected" in st["text"]) else mavlink.MAV_SEVERITY_INFO
                    self.statustext(sev, st["text"])
                self.v.status = st
                self.status_wall = time.monotonic()
                self.on_status_change(st)
            elif name == "param":
                _, r = msg.decode(b, msg.Kind.PARAM)
                self.v.params[msg.text(r["name"])] = (float(r["value"]), int(r["index"]), int(r["count"]),
                                                      bool(r["ptype"]))
            elif name == "reply":
                _, r = msg.decode(b, msg.Kind.REPLY)
                self._on_reply(int(r["request_id"]), Result(int(r["result"])), msg.text(r["text"]), float(r["value"]))
        except msg.MessageError as exc:
            self.drops.drop(name, exc)

    def on_status_change(self, st: dict) -> None:
        """What MAVLink sends on change, on every link: mission progress, the landed state, the mode."""
        prev, self.shown = self.shown, {"reached_n": st["mission_reached_n"], "mode": st["mode"], "landed": st["landed"],
                                        "mission": (st["mission_seq"], st["mission_state"], st["mission_count"])}
        self.missions.current = max(int(st["mission_seq"]), 0)  # the download marks the vehicle's current item
        if not prev:
            return
        # The status comes at <= 10 Hz: items that finish at once (DO_CHANGE_SPEED, a takeoff or a
        # waypoint followed by one) are several reach events in one status. Items are reached in order,
        # so n events ending at item r are r-n+1..r.
        n = (int(st["mission_reached_n"]) - int(prev["reached_n"])) & 0xFFFF
        last = int(st["mission_reached"])
        reached = range(last - n + 1 if n <= min(last + 1, 16) else last, last + 1) if n and last >= 0 else ()
        for lk in self.links:
            for seq in reached:
                lk.send(lk.mav.mission_item_reached_encode(seq))
            if self.shown["mission"] != prev["mission"]:
                self.send_stream(lk, "MISSION_CURRENT")
            if st["landed"] != prev["landed"]:  # before the mode: "takeoff complete" is both at once
                self.send_stream(lk, "EXTENDED_SYS_STATE")
            if st["mode"] != prev["mode"]:
                self.send_stream(lk, "CURRENT_MODE")
                self.heartbeat(lk)  # PX4 and ArduPilot also send one at once on a mode change

    def _on_reply(self, rid: int, result: Result, text: str, value: float) -> None:
        p = self.pending.pop(rid, None)
        if p is None:
            return
        if p.kind == "callback":
            return p.on_reply(int(result), text)
        if p.kind == "command":
            p.link.send(self.mav(p.link).command_ack_encode(p.command, int(result), 0, 0, p.sender[0], p.sender[1]))
            if result != Result.ACCEPTED and text:
                self.statustext(mavlink.MAV_SEVERITY_WARNING, text, p.link)
        elif p.kind == "param":
            if p.param_name in self.v.params and math.isfinite(value):
                # the reply carries the value now in force; the PARAM message may come after it
                old = self.v.params[p.param_name]
                self.v.params[p.param_name] = (value, old[1], old[2], old[3])
            if p.param_name:
                self.send_param(p.link, p.param_name)
                if result != Result.ACCEPTED:
                    self.statustext(mavlink.MAV_SEVERITY_WARNING, f"param {p.param_name}: {text}"[:50], p.link)

    def expire_pending(self) -> None:
        now = time.monotonic()
        for rid, p in list(self.pending.items()):
            if now > p.deadline:
                del self.pending[rid]
                if p.kind == "callback":
                    p.on_reply(int(Result.FAILED), "autopilot did not answer")
                elif p.kind == "command":
                    p.link.send(self.mav(p.link).command_ack_encode(p.command, mavlink.MAV_RESULT_FAILED, 0, 0,
                                                                    p.sender[0], p.sender[1]))
                    self.statustext(mavlink.MAV_SEVERITY_ERROR, "autopilot did not answer", p.link)

    # --- MAVLink helpers -------------------------------------------------------------------
    @staticmethod
    def mav(link: Link):
        return link.mav

    def statustext(self, severity: int, text: str, link: Link | None = None) -> None:
        for lk in ([link] if link else self.links):
            lk.send(lk.mav.statustext_encode(severity, text[:50].encode()))

    def ack(self, link: Link, m, command: int, result: int) -> None:
        link.send(link.mav.command_ack_encode(command, result, 0, 0, m.get_srcSystem(), m.get_srcComponent()))

    def for_us(self, m) -> bool:
        ts = getattr(m, "target_system", None)
        tc = getattr(m, "target_component", None)
        if ts not in (None, 0, self.sysid) or tc not in (None, 0, 1):
            self.counters["wrong_target"] += 1
            return False
        return True

    # --- outgoing messages -----------------------------------------------------------------
    def heartbeat(self, link: Link) -> None:
        st = self.v.status
        armed = bool(st and st["armed"])
        mode = FlightMode(st["mode"]) if st else FlightMode.IDLE
        base = (mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
                | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED | (mavlink.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0))
        if st is None or self.v.y is None:
            status = mavlink.MAV_STATE_BOOT
        elif st["failsafe"] or st["state_age_s"] > 1.0 or self.autopilot_silent():
            status = mavlink.MAV_STATE_CRITICAL
        else:
            status = mavlink.MAV_STATE_ACTIVE if armed else mavlink.MAV_STATE_STANDBY
        hb = link.mav.heartbeat_encode(mavlink.MAV_TYPE_TRICOPTER, mavlink.MAV_AUTOPILOT_GENERIC, base,
                                       custom_mode(mode), status)
        link.send(hb)
        if self.mirror is not None and link is self.links[0]:  # the health check's copy (send-only)
            try:
                self.mirror[0].sendto(hb.pack(self.mirror[1]), self.mirror[2])
            except OSError:
                pass  # no health check listening right now

    def autopilot_silent(self) -> bool:
        """No status from the autopilot for 1.5 s of wall clock (it publishes at >= 2 Hz): gone."""
        return time.monotonic() - self.status_wall > 1.5

    def send_stream(self, link: Link, name: str) -> None:
        mv, y, st = link.mav, self.v.y, self.v.status
        t_ms = int(self.now() * 1000) & 0xFFFFFFFF
        if name == "HEARTBEAT":
            return self.heartbeat(link)
        if name == "SYSTEM_TIME":
            return link.send(mv.system_time_encode(int(time.time() * 1e6), t_ms))
        if name == "SYS_STATUS":
            present = (mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
                       | mavlink.MAV_SYS_STATUS_SENSOR_GPS | mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
                       | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
                       | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | mavlink.MAV_SYS_STATUS_PREARM_CHECK)
            health = present if (st and not st["failsafe"] and not self.autopilot_silent()) else 0
            if st and not st["armed"] and st["state_age_s"] > 1.0:  # arming would be refused (stale state);
                health &= ~mavlink.MAV_SYS_STATUS_PREARM_CHECK    # always healthy when armed (MAVLink spec)
            drops = (sum(self.drops.counts.values()) + sum(self.counters.values())
                     + sum(lk.rx_bad + lk.rx_unsigned for lk in self.links))
            # errors_comm: "dropped packets on all links (corrupted on reception)": every message
            # refused (malformed, wrong target, non-finite, unsigned) and every Zenoh drop
            return link.send(mv.sys_status_encode(present, present, health, 200, 16800, -1, 100, 0,
                                                  min(drops, 0xFFFF), 0, 0, 0, 0))
        if name == "BATTERY_STATUS":
            return link.send(mv.battery_status_encode(0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO,
                                                      2500, [4200, 4200, 4200, 4200] + [65535] * 6, -1, -1, -1, 100))
        if name == "EXTENDED_SYS_STATE":
            landed = st["landed"] if st else LandedState.UNDEFINED
            return link.send(mv.extended_sys_state_encode(mavlink.MAV_VTOL_STATE_UNDEFINED, landed))
        if name == "MISSION_CURRENT":
            return self.send_mission_current(link)
        if name == "CURRENT_MODE":
            mode = FlightMode(st["mode"]) if st else FlightMode.IDLE
            cm = custom_mode(mode)
            return link.send(mv.current_mode_encode(standard_mode(mode), cm, cm))
        if name == "AVAILABLE_MODES_MONITOR":
            return link.send(mv.available_modes_monitor_encode(0))  # the set of modes never changes
        if name == "HOME_POSITION":
            h = self.home
            q = [1.0, 0.0, 0.0, 0.0]
            return link.send(mv.home_position_encode(int(h.lat_deg * 1e7), int(h.lon_deg * 1e7), int(h.alt_m * 1000),
                                                     0.0, 0.0, 0.0, q, 0.0, 0.0, 0.0))
        if y is None:
            return
        x_enu, v_enu = y[0:3], y[7:10]
        R_ned = ned.R_enu_flu_to_ned_frd(so3.quat_to_rot(y[3:7]))
        w_frd = ned.flu_to_frd(y[10:13])
        if name == "ATTITUDE":
            r, p, yw = ned.euler_ned_frd(R_ned)
            return link.send(mv.attitude_encode(t_ms, r, p, yw, *w_frd))
        if name == "ATTITUDE_QUATERNION":
            q = ned.quat_enu_flu_to_ned_frd(y[3:7])
            return link.send(mv.attitude_quaternion_encode(t_ms, *q, *w_frd))
        if name == "LOCAL_POSITION_NED":
            p_ned, v_ned = ned.enu_to_ned(x_enu), ned.enu_to_ned(v_enu)
            return link.send(mv.local_position_ned_encode(t_ms, *p_ned, *v_ned))
        lat, lon, alt = ned.local_enu_to_global(x_enu, self.home)
        v_ned = ned.enu_to_ned(v_enu)
        if name == "GLOBAL_POSITION_INT":
            return link.send(mv.global_position_int_encode(
                t_ms, int(lat * 1e7), int(lon * 1e7), int(alt * 1000), int(x_enu[2] * 1000),
                int(v_ned[0] * 100), int(v_ned[1] * 100), int(v_ned[2] * 100), ned.heading_cdeg(R_ned)))
        if name == "GPS_RAW_INT":
            return link.send(mv.gps_raw_int_encode(int(self.now() * 1e6), mavlink.GPS_FIX_TYPE_3D_FIX, int(lat * 1e7),
                                                   int(lon * 1e7), int(alt * 1000), 80, 120,
                                                   int(np.hypot(v_ned[0], v_ned[1]) * 100), 65535, 16))
        if name == "VFR_HUD":
            return link.send(mv.vfr_hud_encode(float(np.hypot(v_ned[0], v_ned[1])), float(np.hypot(v_ned[0], v_ned[1])),
                                               ned.heading_cdeg(R_ned) // 100, 0, float(alt), float(-v_ned[2])))
        if name == "POSITION_TARGET_LOCAL_NED":
            tgt = self.pos_target_enu if self.pos_target_enu is not None else (
                st["x_ref"] if st is not None and np.all(np.isfinite(st["x_ref"])) else None)
            if tgt is None:
                return
            p_ned = ned.enu_to_ned(np.asarray(tgt))
            return link.send(mv.position_target_local_ned_encode(t_ms, mavlink.MAV_FRAME_LOCAL_NED, 0b0000_1111_1111_1000,
                                                                 *p_ned, 0, 0, 0, 0, 0, 0, 0, 0))
        if name == "ATTITUDE_TARGET":
            if self.att_target_R is not None:
                q = ned.quat_enu_flu_to_ned_frd(so3.rot_to_quat(self.att_target_R))
            elif st is not None and np.all(np.isfinite(st["q_ref"])):
                q = ned.quat_enu_flu_to_ned_frd(st["q_ref"])
            else:
                return
            return link.send(mv.attitude_target_encode(t_ms, 0b0000_0111, list(q), 0, 0, 0, 0.0))

    def send_mission_current(self, link: Link, seq: int | None = None) -> None:
        """MISSION_CURRENT from the vehicle's status; ``seq``: the item just set current (its status may
        not be here yet). total is UINT16_MAX without a mission (0 would mean "not supported")."""
        st = self.v.status
        count = int(st["mission_count"]) if st else 0
        if seq is None:
            seq = max(int(st["mission_seq"]), 0) if st else 0
        state = int(st["mission_state"]) if st else mavlink.MISSION_STATE_UNKNOWN
        in_mission = 1 if (st and FlightMode(st["mode"]) == FlightMode.MISSION) else 2
        link.send(link.mav.mission_current_encode(seq, count if count > 0 else 0xFFFF, state, in_mission))

    def send_param(self, link: Link, name: str) -> None:
        if name not in self.v.params:
            return
        value, index, count, is_int = self.v.params[name]
        if is_int:
            link.send(link.mav.param_value_encode(name.encode(), f32_bits_of_int(int(value)), mavlink.MAV_PARAM_TYPE_INT32,
                                                  count, index))
        else:
            link.send(link.mav.param_value_encode(name.encode(), value, mavlink.MAV_PARAM_TYPE_REAL32, count, index))

    def send_autopilot_version(self, link: Link) -> None:
        uid = (0x5443 << 48) | (0x5349 << 32) | (self.vid + 1)
        link.send(link.mav.autopilot_version_encode(CAPABILITIES, (0 << 24) | (1 << 16) | (0 << 8) | 255, 0, 0, 0,
                                                    [0] * 8, [0] * 8, [0] * 8, 0, 0, uid, [0] * 18))

    def send_available_modes(self, link: Link, index: int) -> None:
        """AVAILABLE_MODES: all of them (index 0) or the one at index 1..N."""
        n = len(AVAILABLE)
        for i, a in enumerate(AVAILABLE, start=1):
            if index in (0, i):
                name = a.name.encode() if a.standard == STD_NON_STANDARD else b""  # GCSs name the standard ones
                link.send(link.mav.available_modes_encode(n, i, a.standard, custom_mode(a.mode), a.properties, name))

    def send_message(self, link: Link, msg_id: int, param2: float = 0.0) -> bool:
        if msg_id == MSG_ID["AUTOPILOT_VERSION"]:
            self.send_autopilot_version(link)
        elif msg_id == MSG_ID["AVAILABLE_MODES"]:
            self.send_available_modes(link, int(param2) if math.isfinite(param2) else 0)
        elif msg_id == MSG_ID["PROTOCOL_VERSION"]:
            payload = struct.pack("<HHH8s8s", 200, 100, 200, b"\0" * 8, b"\0" * 8)
            if link.mav.signing.sign_outgoing:
                signing.refresh_timestamp(link.mav)
            link.send_bytes(raw_v2_frame(link.mav, 300, PROTOCOL_VERSION_CRC_EXTRA, payload))
        elif msg_id in ID_NAME:
            self.send_stream(link, ID_NAME[msg_id])
        else:
            return False
        return True

    # --- incoming messages -----------------------------------------------------------------
    def handle(self, link: Link, m) -> None:
        t = m.get_type()
        if t == "HEARTBEAT":
            if m.type in GCS_TYPES:
                link.last_gcs_hb = self.now()
            return
        if not self.for_us(m):
            return
        if t in ("COMMAND_LONG", "COMMAND_INT"):
            return self.on_command(link, m)
        if t == "PARAM_REQUEST_LIST":
            self.log.info("PARAM_REQUEST_LIST: sending %d parameters", len(self.v.params))
            for name in sorted(self.v.params, key=lambda n: self.v.params[n][1]):
                self.send_param(link, name)
            return
        if t == "PARAM_REQUEST_READ":
            name = m.param_id.rstrip("\x00") if isinstance(m.param_id, str) else m.param_id.decode().rstrip("\x00")
            if m.param_index >= 0:
                name = next((n for n, v in self.v.params.items() if v[1] == m.param_index), "")
            if name in self.v.params:
                self.send_param(link, name)
            return
        if t == "PARAM_SET":
            return self.on_param_set(link, m)
        if t == "SET_POSITION_TARGET_LOCAL_NED":
            return self.on_position_target(link, m)
        if t == "SET_ATTITUDE_TARGET":
            return self.on_attitude_target(link, m)
        if t == "TIMESYNC":
            if m.tc1 == 0:
                link.send(link.mav.timesync_encode(int(self.now() * 1e9), m.ts1))
            return
        if t == "REQUEST_DATA_STREAM":
            names = DATA_STREAMS.get(m.req_stream_id, ())
            for n in names:
                if m.start_stop and m.req_message_rate > 0:
                    link.interval[MSG_ID[n]] = 1.0 / m.req_message_rate
                elif not m.start_stop:
                    link.interval[MSG_ID[n]] = math.inf
            return
        if self.missions.handle(link, m):
            return
        if t == "MISSION_SET_CURRENT":  # deprecated for MAV_CMD_DO_SET_MISSION_CURRENT, still sent by GCSs
            def done(result: int, text: str, lk=link, seq=int(m.seq)) -> None:
                if result != Result.ACCEPTED:
                    self.statustext(mavlink.MAV_SEVERITY_WARNING, text or "set current refused", lk)
                    return self.send_mission_current(lk)  # says what is current still
                self.send_mission_current(lk, seq)  # emitted whether or not the item changed (the spec)
            self._request(Command.MISSION_CURRENT, [float(m.seq)], kind="callback", on_reply=done)
            return
        if t == "PING":
            if m.target_system == 0 and m.target_component == 0:  # a request (an answer is addressed to someone)
                link.send(link.mav.ping_encode(m.time_usec, m.seq, m.get_srcSystem(), m.get_srcComponent()))
            return
        if t == "SETUP_SIGNING":
            return self.on_setup_signing(link, m)
        if t == "FILE_TRANSFER_PROTOCOL":
            return self.on_ftp(link, m)
        self.counters["unsupported_msg"] += 1

    def on_setup_signing(self, link: Link, m) -> None:
        """A new key (all zeros: signing off), only on a trusted link; refused and counted elsewhere."""
        if not link.trusted:
            self.counters["setup_signing_refused"] += 1
            self.log.warning("SETUP_SIGNING on the untrusted %s link refused", link.name)
            self.statustext(mavlink.MAV_SEVERITY_WARNING, "SETUP_SIGNING refused: link not trusted", link)
            return
        key = bytes(m.secret_key)
        try:
            self.set_signing_key(None if not any(key) else key)
        except OSError as exc:
            self.log.error("SETUP_SIGNING: key file %s not written (%s): key unchanged", self.key_file, exc)
            self.statustext(mavlink.MAV_SEVERITY_ERROR, "SETUP_SIGNING failed: key file not written", link)
            return
        if any(key) and int(m.initial_timestamp) < 1 << 48:  # the sender's initial timestamp, if ahead of ours
            for lk in self.links:
                lk.mav.signing.timestamp = max(lk.mav.signing.timestamp, int(m.initial_timestamp))
        self.statustext(mavlink.MAV_SEVERITY_NOTICE, f"signing {'off' if not any(key) else 'on'}")

    def on_ftp(self, link: Link, m) -> None:
        """No MAVFTP server: NAK every request at once (ERR_UnknownCommand), so a client that tries FTP
        first (MAVProxy fetches @PARAM/param.pck) falls back to the parameter protocol without waiting
        for its timeout. The reply header echoes the session, names the request opcode and has seq + 1."""
        req = bytes(m.payload[:12]).ljust(12, b"\0")
        seq, session, opcode = struct.unpack_from("<HBB", req)
        if opcode in (FTP_OP_ACK, FTP_OP_NAK):  # a reply, not a request
            return
        payload = struct.pack("<HBBBBBBI", (seq + 1) & 0xFFFF, session, FTP_OP_NAK, 1, opcode, 0, 0, 0) \
            + bytes([FTP_ERR_UNKNOWN_COMMAND])
        link.send(link.mav.file_transfer_protocol_encode(0, m.get_srcSystem(), m.get_srcComponent(),
                                                         list(payload.ljust(251, b"\0"))))

    def on_command(self, link: Link, m) -> None:
        c = m.command
        is_int = m.get_type() == "COMMAND_INT"
        p = [m.param1, m.param2, m.param3, m.param4, m.x, m.y, m.z] if is_int else \
            [m.param1, m.param2, m.param3, m.param4, m.param5, m.param6, m.param7]
        sender = (m.get_srcSystem(), m.get_srcComponent())
        A = mavlink
        if c == A.MAV_CMD_REQUEST_MESSAGE:
            if math.isfinite(p[0]) and int(p[0]) == MSG_ID["AVAILABLE_MODES"] and \
                    math.isfinite(p[1]) and not 0 <= int(p[1]) <= len(AVAILABLE):
                return self.ack(link, m, c, A.MAV_RESULT_DENIED)
            ok = math.isfinite(p[0]) and self.send_message(link, int(p[0]), p[1])
            return self.ack(link, m, c, A.MAV_RESULT_ACCEPTED if ok else A.MAV_RESULT_DENIED)
        if c == A.MAV_CMD_SET_MESSAGE_INTERVAL:
            if not (math.isfinite(p[0]) and math.isfinite(p[1])) or int(p[0]) not in ID_NAME:
                return self.ack(link, m, c, A.MAV_RESULT_DENIED)
            mid, us = int(p[0]), p[1]
            name = ID_NAME[mid]
            if us == -1:
                link.interval[mid] = math.inf
            elif us == 0:
                link.interval[mid] = 1.0 / DEFAULT_RATES.get(name, 1.0)
            elif us > 0:
                link.interval[mid] = max(us * 1e-6, 0.02)  # telemetry is 50 Hz
            else:
                return self.ack(link, m, c, A.MAV_RESULT_DENIED)
            link.next_due.pop(mid, None)
            return self.ack(link, m, c, A.MAV_RESULT_ACCEPTED)
        if c == A.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            self.send_autopilot_version(link)
            return self.ack(link, m, c, A.MAV_RESULT_ACCEPTED)
        if c == A.MAV_CMD_REQUEST_PROTOCOL_VERSION:
            self.send_message(link, MSG_ID["PROTOCOL_VERSION"])
            return self.ack(link, m, c, A.MAV_RESULT_ACCEPTED)
        if c == A.MAV_CMD_GET_HOME_POSITION:
            self.send_stream(link, "HOME_POSITION")
            return self.ack(link, m, c, A.MAV_RESULT_ACCEPTED)
        fwd = None
        if c == A.MAV_CMD_COMPONENT_ARM_DISARM:
            if p[0] not in (0.0, 1.0):
                return self.ack(link, m, c, A.MAV_RESULT_DENIED)
            force = 1.0 if p[1] == FORCE_MAGIC else 0.0
            fwd = (Command.ARM if p[0] == 1.0 else Command.DISARM, [force])
        elif c == A.MAV_CMD_NAV_TAKEOFF:
            alt = p[6]
            if math.isfinite(alt) and alt > self.home.alt_m:  # AMSL (PX4)
                h = alt - self.home.alt_m
            elif math.isfinite(alt) and alt > 0:  # a relative height (ArduPilot-style senders)
                h = alt
            else:
                h = float("nan")  # the TKO_HEIGHT parameter
            fwd = (Command.TAKEOFF, [h])
        elif c == A.MAV_CMD_NAV_LAND:
            fwd = (Command.LAND, [])
        elif c == A.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            fwd = (Command.RETURN, [])
        elif c == A.MAV_CMD_DO_SET_MODE:
            if not all(math.isfinite(v) for v in p[:3]):
                return self.ack(link, m, c, A.MAV_RESULT_DENIED)
            if p[1] >= 1 << 16:  # a whole custom_mode as in the heartbeat (MAVProxy's `mode <number>`)
                main, sub = (int(p[1]) >> 16) & 0xFF, (int(p[1]) >> 24) & 0xFF
            else:  # PX4 / MAVSDK: p2 the main mode, p3 the sub-mode
                main, sub = int(p[1]), int(p[2])
            mode = from_px4(main, sub)
            if mode is None:
                self.statustext(A.MAV_SEVERITY_WARNING, f"mode {main}.{sub} not supported", link)
                return self.ack(link, m, c, A.MAV_RESULT_DENIED)
            fwd = (Command.SET_MODE, [float(mode)])
        elif c == A.MAV_CMD_DO_SET_STANDARD_MODE:
            mode = from_standard(int(p[0])) if math.isfinite(p[0]) else None
            if mode is None:  # "If the specified mode is not supported, the vehicle should ACK with FAILED"
                self.statustext(A.MAV_SEVERITY_WARNING, f"standard mode {p[0]:g} not available", link)
                return self.ack(link, m, c, A.MAV_RESULT_FAILED)
            fwd = (Command.SET_MODE, [float(mode)])
        elif c == A.MAV_CMD_DO_SET_MISSION_CURRENT:
            # p1: the item, -1 the current one (a reset); out of range, or no mission: FAILED (the spec);
            # MISSION_CURRENT is emitted whether or not the item changed
            if not math.isfinite(p[0]):
                return self.ack(link, m, c, A.MAV_RESULT_DENIED)
            st = self.v.status
            seq = int(p[0]) if int(p[0]) != -1 else (int(st["mission_seq"]) if st else -1)
            if seq < 0:
                self.statustext(A.MAV_SEVERITY_WARNING, "set current refused: no such item" if int(p[0]) != -1
                                else "set current refused: no mission", link)
                return self.ack(link, m, c, A.MAV_RESULT_FAILED)

            def done(result: int, text: str, lk=link, msg_in=m, seq=seq) -> None:
                self.ack(lk, msg_in, A.MAV_CMD_DO_SET_MISSION_CURRENT,
                         A.MAV_RESULT_FAILED if result == Result.DENIED else int(result))
                if result != Result.ACCEPTED:
                    self.statustext(A.MAV_SEVERITY_WARNING, text or "set current refused", lk)
                    return self.send_mission_current(lk)
                self.send_mission_current(lk, seq)
            self._request(Command.MISSION_CURRENT, [float(seq)], kind="callback", on_reply=done)
            return
        elif c == A.MAV_CMD_MISSION_START:
            # p1 first item, p2 last item; the common "0, 0" (QGroundControl, MAVProxy) is the whole mission
            first = float(int(p[0])) if math.isfinite(p[0]) and p[0] >= 0 else math.nan
            last = float(int(p[1])) if math.isfinite(p[1]) and p[1] > 0 and p[1] >= p[0] else math.nan
            fwd = (Command.MISSION_START, [first, last])
        elif c == A.MAV_CMD_DO_REPOSITION:
            lat = p[4] * 1e-7 if is_int else p[4]
            lon = p[5] * 1e-7 if is_int else p[5]
            if math.isfinite(lat) and math.isfinite(lon) and math.isfinite(p[6]):
                x = ned.global_to_local_enu(lat, lon, p[6], self.home)
            else:
                x = [math.nan] * 3
            yaw = math.radians(p[3]) if math.isfinite(p[3]) else math.nan
            # yaw in NED (clockwise from north) -> rotation about E3 in ENU
            fwd = (Command.REPOSITION, [x[0], x[1], x[2], (math.pi / 2 - yaw) if math.isfinite(yaw) else math.nan])
        if fwd is None:
            return self.ack(link, m, c, A.MAV_RESULT_UNSUPPORTED)
        self._request(fwd[0], fwd[1], link=link, mav_cmd=c, sender=sender)

    def on_param_set(self, link: Link, m) -> None:
        name = m.param_id.rstrip("\x00") if isinstance(m.param_id, str) else m.param_id.decode().rstrip("\x00")
        if name not in self.v.params:
            self.statustext(mavlink.MAV_SEVERITY_WARNING, f"unknown parameter {name}"[:50], link)
            return
        is_int = self.v.params[name][3]
        value = float(int_of_f32_bits(m.param_value)) if (is_int and m.param_type == mavlink.MAV_PARAM_TYPE_INT32) \
            else float(m.param_value)
        if not math.isfinite(value):
            self.counters["non_finite"] += 1
            self.statustext(mavlink.MAV_SEVERITY_WARNING, f"param {name}: not finite"[:50], link)
            return self.send_param(link, name)
        self._request(Command.PARAM_SET, [value], name=name, kind="param", link=link)

    def on_position_target(self, link: Link, m) -> None:
        tm = m.type_mask
        pos_ok = not tm & 0b111
        p = np.array([m.x, m.y, m.z])
        if pos_ok and not np.all(np.isfinite(p)):
            self.counters["non_finite"] += 1
            self.statustext(mavlink.MAV_SEVERITY_WARNING, "position setpoint rejected: not finite", link)
            return
        y = self.v.y
        if y is None:
            return
        vel = None if tm & 0b111000 else np.array([m.vx, m.vy, m.vz])
        acc = None if tm & 0b111000000 else np.array([m.afx, m.afy, m.afz])
        for arr in (vel, acc):
            if arr is not None and not np.all(np.isfinite(arr)):
                self.counters["non_finite"] += 1
                self.statustext(mavlink.MAV_SEVERITY_WARNING, "setpoint rejected: not finite", link)
                return
        yaw_now = ned.euler_ned_frd(ned.R_enu_flu_to_ned_frd(so3.quat_to_rot(y[3:7])))[2]
        try:  # the frame rules (LOCAL_NED, LOCAL_OFFSET_NED, BODY_NED, BODY_OFFSET_NED) live in ned.py
            p_ned, v_ned, a_ned = ned.position_target_to_local_ned(
                m.coordinate_frame, p if pos_ok else None, vel, acc, ned.enu_to_ned(y[0:3]), yaw_now)
        except ValueError as exc:
            self.statustext(mavlink.MAV_SEVERITY_WARNING, str(exc)[:50], link)
            return
        x_enu = ned.ned_to_enu(p_ned) if p_ned is not None else None
        v_ff = ned.ned_to_enu(v_ned) if v_ned is not None else None
        a_ff = ned.ned_to_enu(a_ned) if a_ned is not None else None
        if x_enu is not None:
            self.pos_target_enu = x_enu
        R = None
        fresh_att = self.now() - self.att_target_t < 1.0
        if fresh_att:
            R = self.att_target_R
        elif not tm & 0b100_0000_0000 and math.isfinite(m.yaw):  # yaw in NED -> level attitude with that heading
            R = ned.R_ned_frd_to_enu_flu(ned.from_euler_ned_frd(0.0, 0.0, m.yaw))
        self.send_setpoint(self.pos_target_enu if x_enu is not None else None, R, v_ff, a_ff)

    def on_attitude_target(self, link: Link, m) -> None:
        if m.type_mask & 128:  # ATTITUDE_IGNORE
            return
        q = np.array(m.q, dtype=float)
        if not np.all(np.isfinite(q)) or abs(np.linalg.norm(q) - 1.0) > 1e-3:
            self.counters["non_finite"] += 1
            self.statustext(mavlink.MAV_SEVERITY_WARNING, "attitude setpoint rejected: bad quaternion", link)
            return
        self.att_target_R = so3.quat_to_rot(ned.quat_ned_frd_to_enu_flu(q / np.linalg.norm(q)))
        self.att_target_t = self.now()
        self.send_setpoint(self.pos_target_enu, self.att_target_R, None, None)

    def send_setpoint(self, x_enu, R, v_ff, a_ff) -> None:
        rec = msg.new(msg.Kind.SETPOINT)
        mask = 0
        if x_enu is not None:
            rec["x_w"], mask = x_enu, mask | msg.SetpointMask.POSITION
        rec["q_wb"] = so3.rot_to_quat(R) if R is not None else (1.0, 0.0, 0.0, 0.0)
        if R is not None:
            mask |= msg.SetpointMask.ATTITUDE
        if v_ff is not None:
            rec["v_ff"], mask = v_ff, mask | msg.SetpointMask.VEL_FF
        if a_ff is not None:
            rec["a_ff"], mask = a_ff, mask | msg.SetpointMask.ACC_FF
        if mask:
            rec["mask"] = mask
            self.pub_sp.put(msg.encode(msg.Kind.SETPOINT, rec, seq=0, t_ns=self.v.t_ns, vehicle=self.vid))

    # --- periodic ----------------------------------------------------------------------------
    def streams(self) -> None:
        now = self.now()
        for link in self.links:
            for mid, iv in link.interval.items():
                if not math.isfinite(iv):
                    continue
                due = link.next_due.get(mid, now)
                if now + 1e-9 >= due:
                    self.send_stream(link, ID_NAME[mid])
                    link.next_due[mid] = max(due + iv, now) if now - due < iv else now + iv

    def refresh_params(self) -> None:
        """Ask the autopilot for its parameter list until it has arrived (it may start later)."""
        w = time.monotonic()
        count = max((v[2] for v in self.v.params.values()), default=-1)
        if len(self.v.params) < count or count < 0:
            if w - self.param_list_asked > 1.0:
                self.param_list_asked = w
                self._request(Command.PARAM_LIST, kind="param")

    def link_failsafe(self) -> None:
        """GCS heartbeat loss while flying: COM_DL_ACT after COM_DL_LOSS_T (simulated time)."""
        gcs = self.links[0]
        st = self.v.status
        if gcs.last_gcs_hb is None or st is None:
            return
        timeout = self.v.params.get("COM_DL_LOSS_T", (10.0,))[0]
        lost = self.now() - gcs.last_gcs_hb > timeout
        flying = st["armed"] and st["landed"] != LandedState.ON_GROUND
        if lost and flying and not self.dl_failsafe:
            self.dl_failsafe = True
            act = int(self.v.params.get("COM_DL_ACT", (2.0,))[0])
            mode = {0: FlightMode.HOLD, 1: FlightMode.LAND}.get(act, FlightMode.RETURN)
            self.log.warning("GCS link lost for %.1f s: %s", timeout, mode.name)
            self.statustext(mavlink.MAV_SEVERITY_CRITICAL, f"GCS link lost: {mode.name.lower()}")
            self._request(Command.SET_MODE, [float(mode)])
        elif not lost:
            self.dl_failsafe = False

    def close(self) -> None:
        for s in self.subs:
            s.undeclare()
        self.session.close()
        for lk in self.links:
            lk.sock.close()
        if self.mirror is not None:
            self.mirror[0].close()
        self.tlog.close()


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="tricopter-bridge", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--vehicle-id", type=int, default=0)
    p.add_argument("--gcs-host", default="127.0.0.1", help="where the GCS link sends (default 127.0.0.1)")
    p.add_argument("--gcs-port", type=int, default=14550)
    p.add_argument("--gcs-local-port", type=int, default=18570, help="local GCS-link port base (+ vehicle id)")
    p.add_argument("--api-host", default="127.0.0.1", help="where the API/offboard link sends")
    p.add_argument("--api-port", type=int, default=14540, help="API link port base (+ vehicle id)")
    p.add_argument("--api-local-port", type=int, default=14580, help="local API-link port base (+ vehicle id)")
    p.add_argument("--home", type=lambda s: tuple(float(v) for v in s.split(",")), default=None, metavar="LAT,LON,ALT")
    p.add_argument("--tlog", default=None, metavar="FILE", help="write every MAVLink message in and out here")
    p.add_argument("--heartbeat-mirror", default=None, metavar="HOST:PORT",
                   help="also send each GCS-link HEARTBEAT there, send-only (the container health check)")
    p.add_argument("--signing-key-file", default=None, metavar="FILE",
                   help="MAVLink 2 signing: the key (64 hex digits, or a passphrase); SETUP_SIGNING writes it here")
    p.add_argument("--trusted-link", action="append", choices=("gcs", "api"), default=None,
                   help="a link that may set the signing key with SETUP_SIGNING (repeatable; default none)")
    p.add_argument("--log-level", default="INFO")
    add_zenoh_args(p)
    return p.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    log = setup_logging(f"bridge[{args.vehicle_id}]", args.log_level)
    stop = StopFlag()
    try:
        b = Bridge(args, log)
    except (signing.SigningError, OSError) as exc:
        log.error("%s", exc)
        return 2
    log.info("vehicle %d = MAVLink system %d: GCS link -> %s:%d, API link -> %s:%d", b.vid, b.sysid, args.gcs_host,
             args.gcs_port, args.api_host, args.api_port + b.vid)
    socks = {lk.sock: lk for lk in b.links}
    try:
        while not stop:
            r, _, _ = select.select(list(socks), [], [], 0.005)
            for s in r:
                lk = socks[s]
                for m in lk.receive():
                    try:
                        b.handle(lk, m)
                    except Exception as exc:  # a message we cannot handle must never stop the bridge
                        b.counters["unsupported_msg"] += 1
                        log.warning("error handling %s: %s", m.get_type(), exc)
            for _ in range(512):
                try:
                    b.handle_zenoh(*b.events.get_nowait())
                except queue.Empty:
                    break
            b.expire_pending()
            b.missions.pos_max_m = b.v.params.get("SP_POS_MAX", (math.inf,))[0]
            b.missions.tick()
            b.refresh_params()
            b.streams()
            b.link_failsafe()
    finally:
        log.info("stopping; counters %s, missions %s, zenoh drops %d, bad MAVLink %s, dropped for signing %s",
                 b.counters, b.missions.counters, b.drops.total, {lk.name: lk.rx_bad for lk in b.links},
                 {lk.name: lk.rx_unsigned for lk in b.links})
        b.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
