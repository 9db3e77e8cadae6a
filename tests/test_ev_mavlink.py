"""External vision over MAVLink across the real processes (--sensors indoor, EKF_EV_SRC = 1).

A pymavlink client plays a user's motion-capture bridge: from the vehicle's SIM_STATE (the truth)
it sends VISION_POSITION_ESTIMATE, then ODOMETRY (vehicle 122) at the 50 Hz of the stream,
stamped with the vehicle's time (the ATTITUDE that goes out with it, in the same pass).
With EKF_EV_SRC set to MAVLink over MAVLink, the simulated vision no longer reaches the estimator,
so this vision is what flies the vehicle: it takes off and holds. HIGHRES_IMU, ESTIMATOR_STATUS
and SIM_STATE arrive. Then the client's vision jumps 10 m: the gate rejects it, nothing is fused,
and the estimator failsafe fires (land) with its STATUSTEXT.

The SITL runs slower than real time (--speed 0.3); every wait is on what the vehicle sends, bounded
generously in wall time, and every loop is bounded in count. Loopback only; every process started
is stopped by its process group and checked dead.
"""

from __future__ import annotations

import math
import struct
import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import development as mavlink

from gcs_bridge import ned
from gcs_bridge.px4_modes import custom_mode
from tests.mavlink_client import DevClient
from tests.procs import Proc
from tricopter_common.messages import FlightMode
from tricopter_common.params import HomePosition

A = mavlink
HOME = HomePosition()
SPEED = "0.3"
INDOOR = ["--sensors", "indoor"]
POS_SIGMA_M = 0.01  # what the client says: SIM_STATE's lat_int / lon_int have ~1 cm steps
ATT_SIGMA_RAD = math.radians(0.2)
TAKEOFF_M = 1.5
JUMP_N_M = 10.0


def _bits(i: int) -> float:
    return struct.unpack("<f", struct.pack("<i", i))[0]


class VisionClient:
    """A DevClient on the API link that answers each SIM_STATE with a vision message and keeps
    what the test looks at. Every read is bounded (the socket's timeout, the loops' counts)."""

    def __init__(self, vid: int, kind: str) -> None:
        self.c = DevClient(14540 + vid)
        self.c.sock.settimeout(0.02)
        self.sysid = vid + 1
        self.kind = kind
        self.offset_ned = np.zeros(3)
        self.t_boot_ms: int | None = None  # the last ATTITUDE's: the vehicle's simulated time
        self.sent = 0
        self.truth_enu: np.ndarray | None = None
        self.seen: dict[str, list] = {}
        self.texts: list[str] = []
        self.mode: int | None = None

    def close(self) -> None:
        self.c.close()

    def pump(self, wall_s: float, until=None) -> bool:
        """Read and answer for up to wall_s of wall time, or until until() holds (checked after each read)."""
        deadline = time.monotonic() + wall_s
        for _ in range(1_000_000):
            for m in self.c._read():
                self._on(m)
            if until is not None and until():
                return True
            if time.monotonic() > deadline:
                return until is None
        return False

    def _on(self, m) -> None:
        t = m.get_type()
        lst = self.seen.setdefault(t, [])
        lst.append(m)
        del lst[:-500]
        if t == "ATTITUDE":
            self.t_boot_ms = m.time_boot_ms
        elif t == "SIM_STATE":
            self._vision(m)
        elif t == "STATUSTEXT":
            self.texts.append(m.text)
        elif t == "HEARTBEAT" and m.get_srcComponent() == 1:
            self.mode = m.custom_mode

    def _vision(self, s) -> None:
        self.truth_enu = ned.global_to_local_enu(s.lat_int * 1e-7, s.lon_int * 1e-7, s.alt, HOME)
        if self.t_boot_ms is None:
            return
        p = ned.enu_to_ned(self.truth_enu) + self.offset_ned
        usec = self.t_boot_ms * 1000  # the ATTITUDE sent with this SIM_STATE: the truth's own time
        cov = [0.0] * 21
        for i, var in zip(ned.URT_DIAGONAL, [POS_SIGMA_M ** 2] * 3 + [ATT_SIGMA_RAD ** 2] * 3, strict=True):
            cov[i] = var
        mav = self.c.mav
        if self.kind == "VISION_POSITION_ESTIMATE":
            m = mav.vision_position_estimate_encode(usec, *p, s.roll, s.pitch, s.yaw, cov, 0)
        else:
            nan3 = [math.nan] * 3
            m = mav.odometry_encode(usec, A.MAV_FRAME_LOCAL_NED, A.MAV_FRAME_BODY_FRD, *p, [s.q1, s.q2, s.q3, s.q4],
                                    *nan3, *nan3, cov, [math.nan] + [0.0] * 20, 0, A.MAV_ESTIMATOR_TYPE_MOCAP, 100)
        self.c.send(m)
        self.sent += 1

    def send_command(self, cmd: int, *p: float) -> None:
        self.c.send(self.c.mav.command_long_encode(self.sysid, 1, cmd, 0, *(list(p) + [0.0] * (7 - len(p)))))

    def command(self, cmd: int, *p: float, wall_s: float = 60.0):
        """Send a command; its final COMMAND_ACK (IN_PROGRESS skipped), pumping meanwhile; None if none."""
        n0 = len(self.seen.get("COMMAND_ACK", []))
        self.send_command(cmd, *p)

        def finals() -> list:
            return [a for a in self.seen.get("COMMAND_ACK", [])[n0:]
                    if a.command == cmd and a.result != A.MAV_RESULT_IN_PROGRESS]
        return finals()[0] if self.pump(wall_s, lambda: bool(finals())) else None

    def interval(self, name: str, hz: float) -> None:
        ack = self.command(A.MAV_CMD_SET_MESSAGE_INTERVAL, getattr(A, f"MAVLINK_MSG_ID_{name}"), 1e6 / hz)
        assert ack is not None and ack.result == A.MAV_RESULT_ACCEPTED, name

    def set_int_param(self, name: str, value: int) -> None:
        n0 = len(self.seen.get("PARAM_VALUE", []))
        self.c.send(self.c.mav.param_set_encode(self.sysid, 1, name.encode(), _bits(value), A.MAV_PARAM_TYPE_INT32))
        ok = self.pump(30.0, lambda: any(m.param_id == name and m.param_value == _bits(value)
                                         for m in self.seen.get("PARAM_VALUE", [])[n0:]))
        assert ok, f"{name} not set to {value}"

    def t_sim(self) -> float:
        return math.nan if self.t_boot_ms is None else self.t_boot_ms * 1e-3


@pytest.fixture
def vehicle(tmp_path):
    started: list = []

    def make(vid: int, kind: str) -> tuple[VisionClient, list[Proc]]:
        ps = [Proc(f"ap{vid}", "autopilot.process", ["--vehicle-id", str(vid), *INDOOR], tmp_path),
              Proc(f"pl{vid}", "plant.process", ["--vehicle-id", str(vid), "--speed", SPEED, *INDOOR], tmp_path),
              Proc(f"br{vid}", "gcs_bridge.process", ["--vehicle-id", str(vid), "--gcs-port", str(24700 + vid)],
                   tmp_path)]
        started.extend(ps)
        vc = VisionClient(vid, kind)
        started.append(vc)
        ready = vc.pump(180.0, lambda: any(h.system_status != A.MAV_STATE_BOOT for h in vc.seen.get("HEARTBEAT", [])))
        assert ready, "\n".join(p.log()[-2000:] for p in ps)
        return vc, ps

    yield make
    for x in started:
        if isinstance(x, VisionClient):
            x.close()
    for x in started:
        if isinstance(x, Proc):
            x.stop()
            assert not x.alive()


def _logs(ps: list[Proc]) -> str:
    return "\n".join(f"--- {p.name}\n{p.log()[-3000:]}" for p in ps)


def test_mavlink_vision_of_either_message_flies_the_vehicle_and_a_10_m_jump_fires_the_estimator_failsafe(vehicle):
    """VISION_POSITION_ESTIMATE through the takeoff and a hold, then ODOMETRY for a hold and the jump
    (one vehicle for both messages: the estimator's part is the same)."""
    vc, ps = vehicle(122, "VISION_POSITION_ESTIMATE")
    for name, hz in (("ATTITUDE", 50.0), ("SIM_STATE", 50.0), ("HIGHRES_IMU", 10.0), ("ESTIMATOR_STATUS", 5.0)):
        vc.interval(name, hz)
    assert vc.pump(30.0, lambda: vc.sent >= 50), f"no SIM_STATE to answer\n{_logs(ps)}"
    vc.set_int_param("EKF_EV_SRC", 1)  # MAVLink only: the plant's simulated vision stops reaching the estimator

    ack = vc.command(A.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert ack is not None and ack.result == A.MAV_RESULT_ACCEPTED, (vc.texts, _logs(ps))
    ack = vc.command(A.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, TAKEOFF_M, wall_s=300.0)
    assert ack is not None and ack.result == A.MAV_RESULT_ACCEPTED, (vc.texts, _logs(ps))
    hold = custom_mode(FlightMode.HOLD)
    assert vc.pump(300.0, lambda: vc.mode == hold), (vc.texts, _logs(ps))

    # it holds, on the estimate the MAVLink vision makes: 2 s of simulated time on each message
    for kind in ("VISION_POSITION_ESTIMATE", "ODOMETRY"):
        vc.kind = kind
        t0, x0 = vc.t_sim(), vc.truth_enu.copy()
        assert vc.pump(120.0, lambda t0=t0: vc.t_sim() >= t0 + 2.0), "simulated time stalled"
        x1 = vc.truth_enu
        assert abs(x1[2] - (TAKEOFF_M + 0.15)) < 0.05, (kind, x1)  # the takeoff height above the resting CM
        assert np.linalg.norm(x1 - x0) < 0.05, (kind, x0, x1)
        lp = vc.seen["LOCAL_POSITION_NED"][-1]
        assert np.linalg.norm(ned.ned_to_enu([lp.x, lp.y, lp.z]) - x1) < 0.05, kind  # the estimate is the truth's
        assert vc.mode == hold and not any("failsafe" in t for t in vc.texts), (kind, vc.texts)

    imu = vc.seen["HIGHRES_IMU"][-1]
    assert imu.fields_updated & 0b111111 == 0b111111 and -11.0 < imu.zacc < -8.5  # FRD: gravity's reaction, up
    est = vc.seen["ESTIMATOR_STATUS"][-1]
    assert est.flags & A.ESTIMATOR_POS_HORIZ_REL and est.flags & A.ESTIMATOR_ATTITUDE, est
    assert est.pos_horiz_ratio < 1.0 and est.pos_horiz_accuracy < 0.05
    assert len(vc.seen["SIM_STATE"]) > 50

    # the vision jumps 10 m north: rejected by the gate, nothing fused, the failsafe lands the vehicle
    t_jump = vc.t_sim()
    vc.offset_ned[:] = (JUMP_N_M, 0.0, 0.0)
    fired = vc.pump(120.0, lambda: any("failsafe: estimate unaided" in t for t in vc.texts))
    vc.offset_ned[:] = 0.0  # the vision back to the truth: fused again before the estimator would reset to it
    assert fired, (vc.texts, _logs(ps))
    # COM_EKF_TO (0.5 s) of simulated time, less what this clock lags the autopilot's (the 50 Hz
    # telemetry, the status path): a wall-clock timer would fire after 0.15 s at --speed 0.3
    assert vc.t_sim() - t_jump >= 0.4, (t_jump, vc.t_sim())
    assert any(t.endswith(": land") for t in vc.texts if "estimate unaided" in t), vc.texts  # COM_EKF_ACT 1
    land = custom_mode(FlightMode.LAND)
    assert vc.pump(60.0, lambda: vc.mode == land), (vc.mode, vc.texts)
    bad = [m for m in vc.seen.get("STATUSTEXT", []) if "estimate unaided" in m.text]
    assert bad and bad[0].severity == A.MAV_SEVERITY_CRITICAL
    for p in ps:
        assert p.alive(), _logs(ps)
