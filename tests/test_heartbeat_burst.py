"""A second client on the GCS link cannot silence the vehicle for the first (the real processes, UDP on
loopback): its burst of well-formed requests, among them SET_MESSAGE_INTERVAL(HEARTBEAT, -1) and
REQUEST_DATA_STREAM(ALL, stop), left the ground station without a heartbeat for 11-13 s before; PX4's
MavlinkReceiver::set_message_interval refuses any change of the HEARTBEAT interval."""

from __future__ import annotations

import socket
import time

from pymavlink.dialects.v20 import common as mavlink

from tests.mavlink_client import sitl  # noqa: F401  (the fixture)

A = mavlink
VID = 114
SYSID = VID + 1
GCS_PORT = 24662  # where the bridge's GCS link sends (the first client, a ground station)
GCS_LOCAL = 18570 + VID  # the bridge's GCS-link socket (gcs_bridge/process.py --gcs-local-port)


def burst(mav: mavlink.MAVLink) -> list[bytes]:
    """One round of a busy second ground station's requests, each well formed."""
    cl = mav.command_long_encode
    return [m.pack(mav) for m in (
        mav.heartbeat_encode(A.MAV_TYPE_GCS, A.MAV_AUTOPILOT_INVALID, 0, 0, 0),
        cl(SYSID, 1, A.MAV_CMD_SET_MESSAGE_INTERVAL, 0, A.MAVLINK_MSG_ID_HEARTBEAT, -1, 0, 0, 0, 0, 0),
        cl(SYSID, 1, A.MAV_CMD_SET_MESSAGE_INTERVAL, 0, A.MAVLINK_MSG_ID_HEARTBEAT, 1e7, 0, 0, 0, 0, 0),
        mav.request_data_stream_encode(SYSID, 1, A.MAV_DATA_STREAM_ALL, 0, 0),
        cl(SYSID, 1, A.MAV_CMD_SET_MESSAGE_INTERVAL, 0, A.MAVLINK_MSG_ID_ATTITUDE, -1, 0, 0, 0, 0, 0),
        cl(SYSID, 1, A.MAV_CMD_REQUEST_MESSAGE, 0, A.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0),
        mav.param_request_list_encode(SYSID, 1),
        mav.mission_request_list_encode(SYSID, 1, A.MAV_MISSION_TYPE_MISSION),
        mav.ping_encode(int(time.time() * 1e6), 0, 0, 0),
        mav.timesync_encode(0, time.monotonic_ns()),
    )]


def test_a_second_clients_burst_leaves_the_first_clients_heartbeat_at_1_hz(sitl):
    _, ps, g = sitl(VID, speed="1", gcs_port=GCS_PORT)
    other = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        other.bind(("127.0.0.1", 0))
        other.settimeout(0.05)
        mav = mavlink.MAVLink(None, 250, 190)
        mav.robust_parsing = True
        for _ in range(20):
            for b in burst(mav):
                other.sendto(b, ("127.0.0.1", GCS_LOCAL))
        # what the second client was told (bounded: 300 datagrams or 5 s)
        acks, texts = [], []
        deadline = time.monotonic() + 5.0
        for _ in range(300):
            if time.monotonic() > deadline or (acks and texts):
                break
            try:
                data = other.recv(65536)
            except TimeoutError:
                continue
            for m in mav.parse_buffer(data) or []:
                if m.get_type() == "COMMAND_ACK" and m.command == A.MAV_CMD_SET_MESSAGE_INTERVAL:
                    acks.append(m.result)
                elif m.get_type() == "STATUSTEXT":
                    texts.append(m.text)
        assert A.MAV_RESULT_FAILED in acks, acks
        assert any("HEARTBEAT interval is fixed" in t for t in texts), texts

        # the first client's heartbeats over the next 8 s of wall time
        g.backlog.clear()
        seen = []
        t_end = time.monotonic() + 8.0
        for _ in range(100):
            left = t_end - time.monotonic()
            if left <= 0:
                break
            if g.recv("HEARTBEAT", left, cond=lambda m: m.get_srcSystem() == SYSID) is not None:
                seen.append(time.monotonic())
        gaps = [b - a for a, b in zip(seen, seen[1:], strict=False)]
        print(f"heartbeats after the burst: {len(seen)} in 8 s, gaps median {sorted(gaps)[len(gaps) // 2]:.2f} s, "
              f"max {max(gaps):.2f} s" if gaps else "no heartbeat gaps")
        # 1 Hz, of simulated time with a floor of once per wall second: the bug was 11-13 s without one
        assert len(seen) >= 5 and max(gaps) < 3.0, (len(seen), gaps)
        assert all(p.alive() for p in ps)
    finally:
        other.close()
