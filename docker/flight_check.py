#!/usr/bin/env python3
"""Fly a containerized SITL vehicle with MAVSDK-Python 4.x and check each step on its telemetry.

    python docker/flight_check.py [--vehicle-id N] [--url udpin://0.0.0.0:14540+N] [--height 2.5]

Connect on the API link (the bridge sends it to API_HOST:14540+N), arm, take off, switch to
offboard and hold a pose rolled 90 deg (position setpoints from MAVSDK's offboard stream, the
attitude as SET_ATTITUDE_TARGET through MavlinkDirect, as tests/test_mavsdk.py does), land and
disarm; with --log-dir, download the flight's ULog (MAVLink's log protocol). Every wait is
bounded. Prints one line per step with its time and what the telemetry said; exits 0 when every
step passed, 1 otherwise. Needs only the `mavsdk` package (4.x, the native binding), not the
project.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import threading
import time
from pathlib import Path

from mavsdk import ComponentType, Configuration, Mavsdk, log_subscribe, log_unsubscribe
from mavsdk.plugins.action import Action
from mavsdk.plugins.log_files import LogFiles, LogFilesResult
from mavsdk.plugins.mavlink_direct import MavlinkDirect, MavlinkMessage
from mavsdk.plugins.offboard import Offboard, OffboardError, PositionNedYaw
from mavsdk.plugins.telemetry import FlightMode, LandedState, Telemetry

Z0 = 0.15  # height of the body origin above the ground when landed [m]
GCS_SYSID, GCS_COMPID = 245, 190  # MAVSDK as a ground station
ULOG_MAGIC = b"ULog\x01\x12\x35"  # a ULog file's first bytes (PX4's file format)


class StepFailed(Exception):
    pass


def until(pred, timeout: float, poll: float = 0.05):
    """pred() until truthy (returned) or the timeout [s] (None)."""
    deadline = time.monotonic() + timeout
    while True:
        v = pred()
        if v or time.monotonic() > deadline:
            return v or None
        time.sleep(poll)


def quat_ned_frd(roll: float, pitch: float, yaw: float) -> list[float]:
    """(w, x, y, z) of the FRD body in NED from ZYX Euler angles [rad]."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return [cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy]


def download_newest_log(system, log_dir: str, step) -> None:
    """The flight's ULog as QGroundControl's Log Download gets it: the newest entry of the vehicle's log
    list (the flight logger began it at the arming and closes it at the disarm), downloaded whole; a
    ULog by its magic bytes."""
    lf = LogFiles(system)
    entries = [e for e in lf.get_entries() if e.size_bytes > 0]  # asked once, as QGroundControl does
    step("log list", entries is not None, f"{len(entries or [])} log(s), newest {entries[-1].date} "
         f"({entries[-1].size_bytes} bytes)" if entries else "no log")
    newest = entries[-1]
    path = Path(log_dir) / f"system-{system.get_system_id()}-log-{newest.id}.ulg"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.unlink(missing_ok=True)  # MAVSDK 4 refused a download onto an existing file: INVALID_ARGUMENT
    done, result = threading.Event(), []

    def progress(res, _data, _ud) -> None:
        if res != LogFilesResult.NEXT:
            result.append(res)
            done.set()

    t = time.monotonic()
    lf.download_log_file_async(newest, str(path), progress)
    ended = done.wait(120)
    data = path.read_bytes() if path.exists() else b""
    step("log download", ended and result == [LogFilesResult.SUCCESS] and data[:7] == ULOG_MAGIC
         and len(data) == newest.size_bytes,
         f"{len(data)} bytes in {time.monotonic() - t:.1f} s, {result[0].name if result else 'no result'}, "
         f"ULog magic {data[:7] == ULOG_MAGIC}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--vehicle-id", type=int, default=0)
    ap.add_argument("--url", default=None, help="MAVSDK connection (default udpin://0.0.0.0:14540+N)")
    ap.add_argument("--height", type=float, default=2.5, help="takeoff height [m]")
    ap.add_argument("--connect-timeout", type=float, default=60.0)
    ap.add_argument("--log-dir", default=None, metavar="DIR",
                    help="after landing, download the flight's ULog there (MAVSDK's log_files plugin)")
    a = ap.parse_args(argv)
    vid, sysid = a.vehicle_id, a.vehicle_id + 1
    url = a.url or f"udpin://0.0.0.0:{14540 + vid}"
    t0 = time.monotonic()
    mavsdk_log: list[str] = []

    def on_log(level, message, file, line):  # noqa: ARG001
        mavsdk_log.append(f"[{level.name}] {message}")
        del mavsdk_log[:-40]
        return True  # keep MAVSDK's own log off the console; printed on failure

    def step(name: str, ok, detail: str = "") -> None:
        print(f"[{time.monotonic() - t0:6.1f} s] {'ok  ' if ok else 'FAIL'} {name}{': ' + detail if detail else ''}",
              flush=True)
        if not ok:
            raise StepFailed(name)

    log_subscribe(on_log)
    sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        sdk.add_any_connection(url)
        system = sdk.first_autopilot(a.connect_timeout)
        step("connect", system is not None and system.get_system_id() == sysid,
             f"{url}, system {system.get_system_id() if system else None} (want {sysid})")
        tel, act, off, direct = Telemetry(system), Action(system), Offboard(system), MavlinkDirect(system)

        pos = until(lambda: (p := tel.position()) and math.isfinite(p.latitude_deg) and p, 30)
        step("telemetry", pos is not None, f"relative altitude {pos.relative_altitude_m:.2f} m" if pos else "none")
        step("armable", until(lambda: tel.health().is_armable, 20) is not None, "health.is_armable")

        act.set_takeoff_altitude(a.height)
        act.arm()
        step("arm", until(tel.armed, 5) is not None, "armed")
        act.takeoff()
        step("takeoff", until(lambda: tel.flight_mode() == FlightMode.HOLD, 30) is not None,
             f"mode {tel.flight_mode().name}")
        z = -(Z0 + a.height)
        alt = tel.position().relative_altitude_m
        step("altitude", abs(alt - (Z0 + a.height)) < 0.1 and tel.in_air(), f"{alt:.2f} m (want {Z0 + a.height:.2f})")

        # offboard as MAVSDK's examples start it: one setpoint (MAVSDK streams it at 20 Hz), then start
        off.set_position_ned(PositionNedYaw(0.0, 0.0, z, 90.0))
        try:
            off.start()
            refused = ""
        except OffboardError as exc:
            refused = f"start refused: {exc}"
        step("offboard", not refused and until(lambda: tel.flight_mode() == FlightMode.OFFBOARD, 5) is not None,
             refused or f"mode {tel.flight_mode().name}")

        # the full pose: position from the stream above, attitude rolled 90 deg, heading east (90 deg)
        fields = json.dumps({"time_boot_ms": 0, "target_system": sysid, "target_component": 1, "type_mask": 0b111,
                             "q": quat_ned_frd(math.pi / 2, 0.0, math.pi / 2), "body_roll_rate": 0.0,
                             "body_pitch_rate": 0.0, "body_yaw_rate": 0.0, "thrust": 0.5,
                             "thrust_body": [0.0, 0.0, 0.0]})
        att_msg = MavlinkMessage(message_name="SET_ATTITUDE_TARGET", system_id=GCS_SYSID, component_id=GCS_COMPID,
                                 target_system_id=sysid, target_component_id=1, fields_json=fields)
        held, e = 0, None
        for _ in range(300):  # 10 Hz, at most 30 s
            direct.send_message(att_msg)
            e = tel.attitude_euler()
            held = held + 1 if abs(e.roll_deg - 90.0) < 1.0 else 0
            if held >= 10:  # within 1 deg for 1 s
                break
            time.sleep(0.1)
        p = tel.position_velocity_ned().position
        step("roll 90", held >= 10 and abs(e.pitch_deg) < 1.0 and abs(e.yaw_deg - 90.0) < 1.0
             and abs(p.north_m) < 0.1 and abs(p.east_m) < 0.1 and abs(p.down_m - z) < 0.1,
             f"roll {e.roll_deg:.1f} pitch {e.pitch_deg:.1f} yaw {e.yaw_deg:.1f} deg, "
             f"NED ({p.north_m:.2f}, {p.east_m:.2f}, {p.down_m:.2f}) m")

        act.land()
        step("land", until(lambda: tel.flight_mode() == FlightMode.LAND, 5) is not None,
             f"mode {tel.flight_mode().name}")
        step("disarm", until(lambda: not tel.armed(), 60) is not None, "disarmed after touchdown")
        on_ground = until(lambda: tel.landed_state() == LandedState.ON_GROUND, 5)  # EXTENDED_SYS_STATE is 2 Hz
        e = tel.attitude_euler()
        alt = tel.position().relative_altitude_m
        step("landed", on_ground is not None and abs(alt - Z0) < 0.05
             and abs(e.roll_deg) < 2.0 and abs(e.pitch_deg) < 2.0,
             f"{tel.landed_state().name}, {alt:.2f} m, roll {e.roll_deg:.1f} pitch {e.pitch_deg:.1f} deg")
        if a.log_dir:
            download_newest_log(system, a.log_dir, step)
        print(f"flight check passed in {time.monotonic() - t0:.1f} s", flush=True)
        return 0
    except StepFailed as exc:
        print(f"flight check FAILED at '{exc}'; MAVSDK's last log lines:\n  " + "\n  ".join(mavsdk_log[-15:]),
              flush=True)
        return 1
    finally:
        sdk.destroy()
        log_unsubscribe()


if __name__ == "__main__":
    sys.exit(main())
