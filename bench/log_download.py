"""Benchmark: the MAVLink log protocol's download rate on loopback (gcs_bridge/logs.py).

Starts `tricopter-sitl` (one vehicle, its data directory a temporary one), puts a log of --mb
megabytes of random bytes in its flight-log directory, and downloads it, --runs times each:
- with pymavlink, as QGroundControl asks (LOG_REQUEST_DATA of the whole log at once), straight
  from the socket;
- with MAVSDK's log_files plugin (46 080-byte chunks, each asked when the last is complete).
Checks each download byte for byte, and prints the medians [MB/s] and their ratio to the bridge's
rate bound (gcs_bridge.logs.RATE_BYTES_S).
"""

from __future__ import annotations

import argparse
import datetime as dt
import os
import re
import select
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pymavlink.dialects.v20 import common  # noqa: E402

from gcs_bridge.logs import PIECE, RATE_BYTES_S  # noqa: E402
from tricopter_common import storage  # noqa: E402

VID = 46


def start(data: Path) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(ROOT), **{storage.DATA_DIR_ENV: str(data)})
    p = subprocess.Popen([sys.executable, "-m", "sitl.launcher", "--vehicle-id", str(VID), "--log-level", "WARNING"],
                         env=env, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, start_new_session=True)
    out, fd = "", p.stdout.fileno()
    os.set_blocking(fd, False)
    deadline = time.monotonic() + 600
    while time.monotonic() < deadline and p.poll() is None and not re.search(r"ready to arm", out):
        if select.select([fd], [], [], 0.2)[0]:
            out += os.read(fd, 65536).decode(errors="replace")
    if "ready to arm" not in out:
        stop(p)
        raise RuntimeError(f"not ready:\n{out[-2000:]}")
    return p


def stop(p: subprocess.Popen) -> None:
    try:
        os.killpg(p.pid, signal.SIGTERM)
        p.wait(30)
    except subprocess.TimeoutExpired:
        os.killpg(p.pid, signal.SIGKILL)
        p.wait()


def pymavlink_once(size: int, log_id: int) -> tuple[float, bytes]:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(0.05)
    mav = common.MAVLink(None, 245, 190)
    bridge = ("127.0.0.1", 14580 + VID)
    buf, seen = bytearray(size), set()
    sock.sendto(mav.log_request_list_encode(VID + 1, 1, 0, 0xFFFF).pack(mav), bridge)
    t0 = time.perf_counter()
    sock.sendto(mav.log_request_data_encode(VID + 1, 1, log_id, 0, 0xFFFFFFFF).pack(mav), bridge)
    deadline = time.monotonic() + 300
    try:
        while len(seen) * PIECE < size and time.monotonic() < deadline:
            try:
                data, _ = sock.recvfrom(65536)
            except TimeoutError:
                continue
            for m in mav.parse_buffer(data) or []:
                if m.get_type() == "LOG_DATA" and m.id == log_id:
                    seen.add(m.ofs)
                    buf[m.ofs:m.ofs + m.count] = bytes(m.data[:m.count])
        took = time.perf_counter() - t0
        sock.sendto(mav.log_request_end_encode(VID + 1, 1).pack(mav), bridge)
    finally:
        sock.close()
    return took, bytes(buf)


def mavsdk_once(lf, entry, path: Path) -> float:
    from mavsdk.plugins.log_files import LogFilesResult

    done, res = threading.Event(), []

    def cb(r, _data, _ud) -> None:
        if r != LogFilesResult.NEXT:
            res.append(r)
            done.set()

    t0 = time.perf_counter()
    lf.download_log_file_async(entry, str(path), cb)
    if not done.wait(300) or res != [LogFilesResult.SUCCESS]:
        raise RuntimeError(f"MAVSDK's download ended {res}")
    return time.perf_counter() - t0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--mb", type=float, default=4.0)
    ap.add_argument("--runs", type=int, default=3)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        data = Path(tmp) / "data"
        p = start(data)
        try:
            size = int(args.mb * 1e6)
            blob = os.urandom(size)
            path = storage.new_log_path(storage.flight_log_dir(data, VID), dt.datetime.now(dt.UTC))
            path.parent.mkdir(parents=True)
            path.write_bytes(blob)
            rates = {"pymavlink (all at once)": [], "MAVSDK log_files (chunks)": []}
            from mavsdk import ComponentType, Configuration, Mavsdk
            from mavsdk.plugins.log_files import LogFiles

            m = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
            try:
                m.add_any_connection(f"udpin://127.0.0.1:{14540 + VID}")
                system = m.first_autopilot(60)
                lf = LogFiles(system)
                (entry,) = lf.get_entries()
                for k in range(args.runs):  # interleaved: both see the same machine
                    took, got = pymavlink_once(size, 0)
                    assert got == blob, "pymavlink's download differs"
                    rates["pymavlink (all at once)"].append(size / took / 1e6)
                    out = Path(tmp) / f"mavsdk-{k}.ulg"
                    took = mavsdk_once(lf, entry, out)
                    assert out.read_bytes() == blob, "MAVSDK's download differs"
                    rates["MAVSDK log_files (chunks)"].append(size / took / 1e6)
            finally:
                m.destroy()
        finally:
            stop(p)
    print(f"log download on loopback, {args.mb:g} MB, {args.runs} runs each; the bridge's bound "
          f"{RATE_BYTES_S / 1e6:g} MB/s")
    for name, r in rates.items():
        med = statistics.median(r)
        print(f"  {name:28s} median {med:.3f} MB/s ({med * 1e6 / RATE_BYTES_S:.2f} of the bound); "
              f"runs {', '.join(f'{v:.3f}' for v in r)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
