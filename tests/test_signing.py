"""MAVLink 2 signing in the bridge, against the real processes, with pymavlink clients.

With a key (--signing-key-file) every message out is signed and every message in that is
unsigned, signed with another key, or replayed is dropped and counted (SYS_STATUS errors_comm,
the bridge's exit log). SETUP_SIGNING is taken only on a link marked trusted (--trusted-link)
and writes the key file atomically; all zeros turns signing off. A bad key file stops the bridge
with exit code 2 (https://mavlink.io/en/guide/message_signing.html).
Vehicle ids 90-94 (GCS-link ports 24690-24694).
"""

from __future__ import annotations

import ast
import os
import re
import socket
import subprocess
import sys
from pathlib import Path

from pymavlink.dialects.v20 import development as mavlink

from gcs_bridge import signing
from tests.mavlink_client import DevClient, SimClock, sitl  # noqa: F401  (the fixture)
from tests.procs import ROOT

A = mavlink
KEY1 = bytes(range(1, 33))
KEY2 = bytes(range(101, 133))
WRONG = bytes(32 * [0x5A])
AUTOPILOT_VERSION = A.MAVLINK_MSG_ID_AUTOPILOT_VERSION


def use_key(c: DevClient, key: bytes | None, link_id: int = 0, accept_unsigned: bool = False) -> None:
    """Sign what c sends with key, and drop what it receives unless signed with it (None: off)."""
    s = c.mav.signing
    s.secret_key = key
    s.sign_outgoing = key is not None
    s.link_id = link_id
    s.timestamp = max(s.timestamp, signing.timestamp_now())
    s.allow_unsigned_callback = (lambda _mav, _msg_id: True) if accept_unsigned else None


def signed_frame(data: bytes) -> bool:
    return data[0] == 0xFD and bool(data[2] & 0x01)


def fresh_frames(c: DevClient) -> list[bytes]:
    """The raw datagrams of the next second from the bridge (at least one HEARTBEAT's worth)."""
    c.backlog.clear()
    c.raw.clear()
    assert c.recv("HEARTBEAT", 15) is not None
    frames = list(c.raw)
    assert frames
    return frames


def frame_timestamp(data: bytes) -> int:
    return int.from_bytes(data[-12:-6], "little")


def forged(key: bytes, msg, sysid: int = 245, compid: int = 190, link_id: int = 0,
           timestamp: int | None = None) -> bytes:
    """msg packed and signed with key by a sender claiming to be sysid/compid on link_id."""
    mav = mavlink.MAVLink(None, sysid, compid)
    mav.signing.secret_key, mav.signing.sign_outgoing, mav.signing.link_id = key, True, link_id
    mav.signing.timestamp = signing.timestamp_now() if timestamp is None else timestamp
    return msg.pack(mav)


def request_version(c: DevClient, target: int):
    return c.mav.command_long_encode(target, 1, A.MAV_CMD_REQUEST_MESSAGE, 0, AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0)


def acked(c: DevClient, timeout: float = 3.0):
    return c.recv("COMMAND_ACK", timeout, cond=lambda m: m.command == A.MAV_CMD_REQUEST_MESSAGE)


def errors_comm(c: DevClient) -> int:
    st = c.recv("SYS_STATUS", 15)
    assert st is not None
    return st.errors_comm


def exit_counters(bridge) -> tuple[dict, dict]:
    """(counters, dropped for signing per link) from the bridge's log line at exit."""
    line = [ln for ln in bridge.log().splitlines() if "stopping; counters" in ln][-1]
    counters = ast.literal_eval(re.search(r"counters (\{.*?\})", line).group(1))
    dropped = ast.literal_eval(re.search(r"dropped for signing (\{.*?\})", line).group(1))
    return counters, dropped


def write_key(path: Path, key: bytes) -> Path:
    path.write_text(key.hex() + "\n")
    return path


def test_signed_client_is_answered_and_the_rest_is_dropped(sitl, tmp_path):
    key_file = write_key(tmp_path / "vehicle.key", KEY1)
    c, ps = sitl(90, bridge_args=["--signing-key-file", str(key_file), "--trusted-link", "api"])
    sysid = 91
    # everything the bridge sends is signed (an unsigned client can still read it)
    assert all(signed_frame(d) for d in fresh_frames(c))
    e0 = errors_comm(c)
    # an unsigned command: dropped, no COMMAND_ACK
    c.send(request_version(c, sysid))
    assert acked(c, 1.5) is None
    # the same key: the bridge's messages verify, the client's signed commands are answered
    use_key(c, KEY1)
    c.backlog.clear()
    assert c.recv("HEARTBEAT", 15) is not None  # a bad signature would be dropped by the client
    c.send(request_version(c, sysid))
    ack = acked(c)
    assert ack is not None and ack.result == A.MAV_RESULT_ACCEPTED
    assert c.recv("AUTOPILOT_VERSION", 3) is not None
    # another key: dropped. Sent in the client's name with a far-future timestamp, it must not
    # poison the client's stream (a forged packet must never make later genuine ones "old")
    c.send_raw(forged(WRONG, request_version(c, sysid), timestamp=signing.timestamp_now() + 10**9))
    assert acked(c, 1.5) is None
    c.send(request_version(c, sysid))
    ack = acked(c)
    assert ack is not None and ack.result == A.MAV_RESULT_ACCEPTED, "a genuine command after a forged one"
    # a replay (the same bytes again): dropped
    frame = request_version(c, sysid).pack(c.mav)
    c.send_raw(frame)
    assert acked(c) is not None
    c.send_raw(frame)
    assert acked(c, 1.5) is None
    # an unsigned stranger does not take the link over: the client keeps its telemetry
    stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        stranger.bind(("127.0.0.1", 0))
        stranger.settimeout(0.5)
        hb = mavlink.MAVLink(None, 250, 190).heartbeat_encode(A.MAV_TYPE_GCS, A.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        stranger.sendto(hb.pack(mavlink.MAVLink(None, 250, 190)), ("127.0.0.1", 14580 + 90))
        c.backlog.clear()
        n = len(SimClock(c).collect("ATTITUDE", 1.0))  # 20 Hz of simulated time
        assert n >= 15, n
        try:
            got = stranger.recv(65536)
        except TimeoutError:
            got = None
        assert got is None, "the bridge answered an unsigned stranger"
    finally:
        stranger.close()
    # counted: unsigned, wrong key, replay, stranger
    st = c.recv("SYS_STATUS", 15, cond=lambda m: m.errors_comm >= e0 + 4)
    assert st is not None, (e0, errors_comm(c))
    assert ps[2].stop() == 0
    counters, dropped = exit_counters(ps[2])
    assert dropped["api"] >= 4 and dropped["gcs"] == 0, dropped


def test_setup_signing_on_the_trusted_link_changes_the_key(sitl, tmp_path):
    (tmp_path / "keys").mkdir()
    key_file = write_key(tmp_path / "keys" / "vehicle.key", KEY1)
    c, ps = sitl(91, bridge_args=["--signing-key-file", str(key_file), "--trusted-link", "api"])
    sysid = 92
    use_key(c, KEY1)
    c.send(request_version(c, sysid))
    assert acked(c) is not None
    # a new key, with an initial timestamp two minutes ahead of the clock
    t_init = signing.timestamp_now() + 120 * 100_000
    c.send(c.mav.setup_signing_encode(sysid, 1, list(KEY2), t_init))
    use_key(c, KEY2)
    st = c.recv("STATUSTEXT", 5, cond=lambda m: "signing on" in m.text)
    assert st is not None, "no STATUSTEXT signed with the new key"
    assert all(signed_frame(d) and frame_timestamp(d) >= t_init for d in fresh_frames(c))  # its initial timestamp
    # the key file holds the new key, owner-only, written whole (no temporary file left)
    assert bytes.fromhex(key_file.read_text().strip()) == KEY2
    assert key_file.stat().st_mode & 0o777 == 0o600
    assert sorted(p.name for p in key_file.parent.iterdir()) == ["vehicle.key"]
    # the old key no longer works, the new one does
    c.send_raw(forged(KEY1, request_version(c, sysid), timestamp=c.mav.signing.timestamp + 10))
    assert acked(c, 1.5) is None
    c.send(request_version(c, sysid))
    ack = acked(c)
    assert ack is not None and ack.result == A.MAV_RESULT_ACCEPTED
    # all zeros: signing off (the file goes, so a restart keeps it off)
    use_key(c, KEY2, accept_unsigned=True)
    c.send(c.mav.setup_signing_encode(sysid, 1, [0] * 32, 0))
    assert c.recv("STATUSTEXT", 5, cond=lambda m: "signing off" in m.text) is not None
    assert not key_file.exists()
    use_key(c, None)
    assert not any(signed_frame(d) for d in fresh_frames(c))
    c.send(request_version(c, sysid))
    ack = acked(c)
    assert ack is not None and ack.result == A.MAV_RESULT_ACCEPTED
    assert ps[2].stop() == 0
    assert ps[2].log().count("MAVLink signing on") == 2 and "MAVLink signing off" in ps[2].log()


def test_setup_signing_on_the_untrusted_gcs_link_is_refused(sitl, tmp_path):
    key_file = write_key(tmp_path / "vehicle.key", KEY1)
    c, ps, g = sitl(92, bridge_args=["--signing-key-file", str(key_file), "--trusted-link", "api"], gcs_port=24692)
    sysid = 93
    use_key(g, KEY1, link_id=7)
    assert g.recv("HEARTBEAT", 15) is not None  # signed with the key on the GCS link too
    g.send(g.mav.setup_signing_encode(sysid, 1, list(KEY2), 0))
    st = g.text("refused")
    assert st is not None and "not trusted" in st.text
    # the key is unchanged, on both links, and so is the file
    g.send(request_version(g, sysid))
    ack = acked(g)
    assert ack is not None and ack.result == A.MAV_RESULT_ACCEPTED
    use_key(c, KEY1)
    c.send(request_version(c, sysid))
    assert acked(c) is not None
    assert bytes.fromhex(key_file.read_text().strip()) == KEY1
    assert ps[2].stop() == 0
    counters, dropped = exit_counters(ps[2])
    assert counters["setup_signing_refused"] == 1, counters


def test_without_a_key_everything_is_unsigned(sitl):
    c, ps = sitl(93)
    sysid = 94
    assert not any(signed_frame(d) for d in fresh_frames(c))
    c.send(request_version(c, sysid))
    ack = acked(c)
    assert ack is not None and ack.result == A.MAV_RESULT_ACCEPTED
    # a signed client is answered too (the signature is not checked without a key)
    use_key(c, KEY1, accept_unsigned=True)
    c.send(request_version(c, sysid))
    assert acked(c) is not None
    # no link is trusted by default: SETUP_SIGNING is refused, signing stays off
    c.send(c.mav.setup_signing_encode(sysid, 1, list(KEY2), 0))
    assert c.text("refused") is not None
    use_key(c, None)
    assert not any(signed_frame(d) for d in fresh_frames(c))
    assert ps[2].stop() == 0
    assert exit_counters(ps[2])[0]["setup_signing_refused"] == 1


def test_a_bad_key_file_stops_the_bridge_and_an_unwritable_one_keeps_the_key(sitl, tmp_path):
    empty = tmp_path / "empty.key"
    empty.write_text("  \n")
    binary = tmp_path / "binary.key"
    binary.write_bytes(b"\xff\xfe\x00\x81" * 8)
    a_dir = tmp_path / "dir.key"
    a_dir.mkdir()
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    for path, why in ((empty, "empty"), (binary, "unreadable"), (a_dir, "unreadable")):
        r = subprocess.run([sys.executable, "-m", "gcs_bridge.process", "--vehicle-id", "94", "--signing-key-file",
                            str(path)], capture_output=True, text=True, timeout=60, cwd=str(ROOT), env=env,
                           stdin=subprocess.DEVNULL)
        out = r.stdout + r.stderr
        assert r.returncode == 2, (path, r.returncode, out[-2000:])
        assert str(path) in out and why in out, out[-2000:]
        assert "Traceback" not in out
    # a key file that cannot be written (its directory is a file): SETUP_SIGNING fails, the key stays
    blocker = tmp_path / "not-a-dir"
    blocker.write_text("")
    c, ps = sitl(94, bridge_args=["--signing-key-file", str(blocker / "vehicle.key"), "--trusted-link", "api"])
    c.send(c.mav.setup_signing_encode(95, 1, list(KEY2), 0))
    assert c.text("failed") is not None
    c.send(request_version(c, 95))
    ack = acked(c)
    assert ack is not None and ack.result == A.MAV_RESULT_ACCEPTED  # unsigned, answered: still off
    assert not any(signed_frame(d) for d in fresh_frames(c))


def test_hand_framed_protocol_version_is_signed_like_pymavlink_signs():
    """PROTOCOL_VERSION is framed by hand (no pymavlink dialect has it): on a signing link the frame
    carries the signed flag and a signature that pymavlink's own check accepts."""
    from gcs_bridge.link import raw_v2_frame
    from gcs_bridge.streams import PROTOCOL_VERSION_CRC_EXTRA

    key = bytes(range(32))
    sender = mavlink.MAVLink(None, 7, 1)
    checker = mavlink.MAVLink(None, 245, 190)
    signing.configure(sender, mavlink.MAVLink(None, 7, 1), key, link_id=3)
    signing.configure(mavlink.MAVLink(None, 245, 190), checker, key, link_id=0)
    frame = raw_v2_frame(sender, 300, PROTOCOL_VERSION_CRC_EXTRA, bytes([200, 0, 100, 0, 200, 0]) + bytes(16))
    assert frame[2] & mavlink.MAVLINK_IFLAG_SIGNED and frame[-13] == 3
    assert checker.check_signature(bytearray(frame), 7, 1)
    fresh = mavlink.MAVLink(None, 245, 190)  # no stream timestamp recorded yet: only the signature decides
    signing.configure(mavlink.MAVLink(None, 245, 190), fresh, key, link_id=0)
    tampered = bytearray(frame)
    tampered[10] ^= 1
    assert not fresh.check_signature(tampered, 7, 1)
    unsigned = raw_v2_frame(mavlink.MAVLink(None, 7, 1), 300, PROTOCOL_VERSION_CRC_EXTRA, bytes([200, 0]))
    assert not unsigned[2] & mavlink.MAVLINK_IFLAG_SIGNED and len(unsigned) == 10 + 1 + 2  # trailing 0 dropped


def test_an_all_zero_key_file_means_signing_off(tmp_path):
    f = tmp_path / "k.key"
    f.write_text("00" * 32)
    assert signing.load_key(f) is None
    f.write_text("ab" * 32)
    assert signing.load_key(f) == bytes([0xAB]) * 32
