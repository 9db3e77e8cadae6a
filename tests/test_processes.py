"""The real plant and autopilot processes over Zenoh (loopback): lockstep, flight, failsafes, bad input."""

from __future__ import annotations

import contextlib
import json
import math
import os
import select
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from sitl.client import VehicleClient
from sitl.metrics import SPINS
from sitl.scenario import PaperRun, run_paper
from tests.procs import ROOT, Vehicle, wait
from tricopter_common import messages as msg
from tricopter_common import so3, topics
from tricopter_common.layout import STATE
from tricopter_common.messages import FlightMode, PlantMode, Result


@pytest.fixture
def vehicle_factory(tmp_path):
    made: list[tuple[Vehicle, VehicleClient]] = []

    def make(vid: int, plant_args=(), ap_args=()):
        v = Vehicle(vid, tmp_path, list(plant_args), list(ap_args))
        made.append([v, None])  # registered first: stopped even if the client cannot connect
        c = VehicleClient(vid)
        made[-1][1] = c
        ok = c.wait_for(lambda c: c.status is not None and c.status["state_age_s"] < 0.3 and c.y is not None, 60)
        assert ok, "vehicle not ready:\n" + v.logs()
        return v, c

    yield make
    for v, c in made:
        if c is not None:
            c.close()
        v.stop()
        assert not v.plant.alive() and not v.ap.alive()


def _takeoff(c: VehicleClient, h: float = 2.0) -> None:
    assert c.arm().result == Result.ACCEPTED
    assert c.takeoff(h).result == Result.ACCEPTED
    # in the air, not only in HOLD: a vehicle already in HOLD on the ground reports HOLD before the takeoff shows
    assert c.wait_for(lambda c: c.status["mode"] == FlightMode.HOLD and c.status["landed"] == msg.LandedState.IN_AIR,
                      60), c.texts


def _stream(c: VehicleClient, x, R, seconds: float, period: float = 0.05) -> None:
    """Send setpoints for `seconds` of simulated time (bounded in wall time too)."""
    t_end = c.t_ns * 1e-9 + seconds
    deadline = time.monotonic() + 20 * seconds + 30
    while c.t_ns * 1e-9 < t_end and time.monotonic() < deadline:
        c.setpoint(x, R)
        t0 = c.t_ns
        c.wait_for(lambda c, t0=t0: c.t_ns - t0 >= period * 1e9, 5.0, poll_s=0.002)
    assert c.t_ns * 1e-9 >= t_end, f"simulated time stalled at {c.t_ns * 1e-9:.2f} s (wanted {t_end:.2f} s)"


def _att_err(c: VehicleClient, R) -> float:
    return float(so3.psi(R, so3.quat_to_rot(c.y[STATE.Q])))


@pytest.mark.scenario
def test_paper_scenario_across_processes_matches_one_process(tmp_path):
    """The first 40 s of Section V's scenario (its settling, the first figure-eight and roll) in
    the real processes, lockstep, bit for bit as in one process. Its bounds over the whole 210 s
    are tests/test_scenario.py's, in one process: the same code, 50 s less of the suite."""
    out = tmp_path / "scn"
    r = subprocess.run([sys.executable, "-m", "sitl.launcher", "--vehicle-id", "20", "--log-level", "WARNING",
                        "scenario", "paper-fig2", "--out", str(out), "--no-figure", "--duration", "40"],
                       cwd=ROOT, env=dict(os.environ, PYTHONPATH=str(ROOT)), capture_output=True, text=True,
                       timeout=900)
    assert r.returncode == 0, r.stdout + r.stderr
    m = json.loads((out / "metrics.json").read_text())
    assert m["sim_time_s"] == pytest.approx(40.0)
    assert m["t_pos_settle_s"] < 1.0 and m["t_att_settle_s"] < 2.0
    one = run_paper(PaperRun(duration_s=40.0), progress=False)
    y = np.load(out / "plant.npz")["y"][:, 0]  # (periods, vehicles, 34): a fleet of one
    assert y.shape == one.y.shape
    # same code, same order of operations, through the fleet path: bit for bit
    assert np.array_equal(y, one.y), np.max(np.abs(y - one.y))


@pytest.mark.scenario
def test_takeoff_roll_flip_land_with_contact_and_limits(vehicle_factory):
    v, c = vehicle_factory(11)  # sitl preset: ground contact, actuator limits, lockstep
    assert c.status["mode"] == FlightMode.IDLE and not c.status["armed"]
    _takeoff(c, 2.0)
    assert abs(c.y[STATE.X][2] - 2.15) < 0.05  # base CM 0.15 m above the feet
    x = np.array([0.0, 0.0, 2.15])
    R90 = so3.rot_x(math.pi / 2)
    _stream(c, x, R90, 1.2)
    assert c.set_mode(FlightMode.OFFBOARD).result == Result.ACCEPTED
    _stream(c, x, R90, 6.0)
    assert _att_err(c, R90) < 1e-4, c.texts
    assert np.linalg.norm(c.y[STATE.X] - x) < 0.02
    # a 180 deg yaw-pitch step: body rotated by pi about (0, 1, 1)/sqrt(2) from the 90 deg roll
    R180 = so3.expm_so3(math.pi * np.array([0.0, 1.0, 1.0]) / math.sqrt(2)) @ R90
    _stream(c, x, R180, 10.0)
    assert _att_err(c, R180) < 1e-4, c.texts
    assert np.linalg.norm(c.y[STATE.X] - x) < 0.05
    assert c.land().result == Result.ACCEPTED
    assert c.wait_for(lambda c: not c.status["armed"], 120), c.texts
    assert abs(c.y[STATE.X][2] - 0.15) < 0.01
    assert c.status["landed"] == msg.LandedState.ON_GROUND
    assert v.plant.alive() and v.ap.alive()


def test_arming_and_setpoints_are_refused_with_reasons(vehicle_factory):
    v, c = vehicle_factory(12)
    r = c.takeoff(2.0)
    assert r.result == Result.TEMPORARILY_REJECTED and "not armed" in r.text
    # PX4: any mode may be selected disarmed; arming in OFFBOARD then needs a setpoint within COM_OF_LOSS_T
    assert c.set_mode(FlightMode.OFFBOARD).result == Result.ACCEPTED
    r = c.arm()
    assert r.result != Result.ACCEPTED and "COM_OF_LOSS_T" in r.text, r
    assert c.set_mode(FlightMode.HOLD).result == Result.ACCEPTED
    _takeoff(c, 1.0)
    # in the air, offboard needs a setpoint first
    r = c.set_mode(FlightMode.OFFBOARD)
    assert r.result == Result.TEMPORARILY_REJECTED and "COM_OF_LOSS_T" in r.text, r
    before = c.status["rejected_setpoints"]
    c.setpoint([0.0, 0.0, float("nan")], np.eye(3))  # NaN: the decoder refuses it
    c.setpoint([5000.0, 0.0, 2.0], np.eye(3))  # out of the envelope
    assert c.wait_for(lambda c: c.status["rejected_setpoints"] >= before + 2, 10)
    assert any("envelope" in t for t in c.texts), c.texts
    r = c.command(msg.Command.DISARM, [0.0])
    assert r.result == Result.DENIED and "in the air" in r.text
    assert c.status["armed"]
    r = c.command(999)
    assert r.result == Result.UNSUPPORTED


def test_parameters_are_range_checked_and_applied_live(vehicle_factory):
    v, c = vehicle_factory(13)
    r = c.get_param("POS_KX")
    assert r.result == Result.ACCEPTED and r.value == 100.0
    r = c.set_param("POS_KX", 1e9)
    assert r.result == Result.DENIED and "outside" in r.text and r.value == 100.0
    r = c.set_param("NO_SUCH_PARAM", 1.0)
    assert r.result == Result.DENIED
    r = c.set_param("POS_KX", 80.0)
    assert r.result == Result.ACCEPTED and r.value == 80.0
    assert c.get_param("POS_KX").value == 80.0
    r = c.command(msg.Command.PARAM_LIST)
    assert r.result == Result.ACCEPTED
    assert c.wait_for(lambda c: len(c.params) >= int(r.value), 10)


def test_bad_messages_on_every_topic_are_dropped_and_counted(vehicle_factory):
    v, c = vehicle_factory(14)
    _takeoff(c, 1.0)
    enc_s, enc_a = msg.BatchEncoder(msg.Kind.STATES, 14, 1), msg.BatchEncoder(msg.Kind.ACTUATORS, 14, 1)
    good_state, good_act = enc_s.pack(1, 0), enc_a.pack(1, 0)
    good_cmd = msg.encode(msg.Kind.COMMAND, {"command": 1}, seq=1, t_ns=0, vehicle=14)
    good_sp = msg.encode(msg.Kind.SETPOINT, {"q_wb": (1, 0, 0, 0), "mask": 1}, seq=1, t_ns=0, vehicle=14)
    other_fleet = msg.BatchEncoder(msg.Kind.STATES, 13, 2).pack(1, 0)  # not this autopilot's vehicles
    nan_act = bytearray(good_act)
    nan_act[32:40] = np.array([np.inf]).tobytes()
    wrong_version = bytearray(good_cmd)
    wrong_version[2] = 99
    # a NaN state is not dropped but answered with no command (tests/test_autopilot_node.py): not sent here,
    # it would stop the rotors in flight
    for topic, bad in ((topics.STATES, good_state[:-3]), (topics.STATES, other_fleet), (topics.ACTUATORS, nan_act),
                       (topics.ACTUATORS, good_act[:10]), (topics.COMMAND, wrong_version),
                       (topics.SETPOINT, good_sp + b"x"), (topics.STATES, wrong_version),
                       (topics.ACTUATORS, bytes(good_act[:2]) + bytes([0x99]) + bytes(good_act[3:]))):
        c.put_raw(topic, bytes(bad))
    assert c.wait_for(lambda c: c.status["dropped"] >= 4 and c.plant_status and c.plant_status["dropped"] >= 3, 10), \
        (c.status, c.plant_status)
    assert v.plant.alive() and v.ap.alive()
    z0 = c.y[STATE.X][2]
    assert c.wait_for(lambda c: c.t_ns > 0, 1)
    t0 = c.t_ns
    assert c.wait_for(lambda c: c.t_ns - t0 > 2e9, 30)
    assert abs(c.y[STATE.X][2] - z0) < 0.02 and c.status["mode"] == FlightMode.HOLD  # still flying
    assert "dropped a message on state" in v.ap.log() and "dropped a message on actuator" in v.plant.log()


def test_killing_the_autopilot_stops_the_rotors_and_it_restarts_cleanly(vehicle_factory):
    v, c = vehicle_factory(15)
    _takeoff(c, 1.0)
    v.ap.kill(signal.SIGKILL)  # the vehicle's Zenoh hub goes with it: read the plant's log meanwhile
    assert wait(lambda: "free-running, rotors stopped" in v.plant.log(), 10), v.logs()
    time.sleep(3.0)  # ~3 s of free-running simulated time: the vehicle falls, the rotors stop
    with c._lock:  # forget what was heard before the kill
        c.status = c.plant_status = None
    v.restart_autopilot()
    assert c.wait_for(lambda c: c.plant_status is not None and c.plant_status["mode"] == PlantMode.LOCKSTEP
                      and c.status is not None and c.status["state_age_s"] < 0.3, 60), v.logs()
    assert "lockstep" in v.plant.log().split("free-running")[-1]
    t0 = c.t_ns
    assert c.wait_for(lambda c: c.t_ns > t0, 10)
    assert c.y[STATE.X][2] < 0.2, c.y[STATE.X]  # it fell to the ground while the autopilot was dead
    assert np.all(np.abs(c.y[SPINS]) < 5.0)  # propellers braked
    assert c.status["mode"] == FlightMode.IDLE and not c.status["armed"]
    assert c.arm().result in (Result.ACCEPTED, Result.DENIED)  # answers again
    assert v.plant.alive()


def test_killing_the_plant_is_a_failsafe_and_it_restarts_cleanly(vehicle_factory):
    v, c = vehicle_factory(16)
    _takeoff(c, 1.0)
    v.plant.kill(signal.SIGKILL)
    assert c.wait_for(lambda c: c.status["failsafe"] != 0 and not c.status["armed"], 10), c.status
    assert any("plant state lost" in t for t in c.texts), c.texts
    assert "plant state lost" in v.ap.log()
    v.restart_plant()
    assert c.wait_for(lambda c: c.status["failsafe"] == 0 and c.status["state_age_s"] < 0.3, 60), v.logs()
    assert c.status["mode"] == FlightMode.IDLE and not c.status["armed"]
    assert c.arm().result == Result.ACCEPTED  # on the ground again: can fly again
    assert v.ap.alive()


@pytest.mark.parametrize("layout", ["fleet", "process-per-vehicle"])
def test_launcher_starts_two_vehicles_and_stops_every_process(tmp_path, layout):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    extra = ["--process-per-vehicle"] if layout == "process-per-vehicle" else []
    p = subprocess.Popen([sys.executable, "-m", "sitl.launcher", "--count", "2", "--vehicle-id", "30", *extra,
                          "--speed", "1", "--log-dir", str(tmp_path), "--ready-timeout", "120"], cwd=ROOT, env=env,
                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True)
    lines: list[str] = []
    try:
        # its last line at the start: every process started, the flight loggers after the vehicles were ready
        for line in read_lines(p, 240, until=lambda ls: any("flight logs:" in ln for ln in ls)):
            lines.append(line)
        assert sum("ready to arm" in ln for ln in lines) == 2, "".join(lines)
        assert any("flight logs: a ULog per flight" in ln and str(tmp_path) in ln for ln in lines), "".join(lines)
        # the launcher's children: "--vehicle-id N --count C" (the launcher's own order is the other one)
        children = [int(x) for x in subprocess.run(["pgrep", "-f", "--", "--vehicle-id 3[01] --count"],
                                                   capture_output=True, text=True).stdout.split()]
        # one plant, autopilot, bridge and flight logger for both, or four per vehicle (and no more: a
        # compile child is gone)
        assert len(children) == (8 if extra else 4), children
        logs = sorted(f.name for f in tmp_path.glob("*.log"))
        assert logs == (["autopilot-30.log", "autopilot-31.log", "bridge-30.log", "bridge-31.log", "logger-30.log",
                         "logger-31.log", "plant-30.log", "plant-31.log"] if extra
                        else ["autopilot.log", "bridge.log", "logger.log", "plant.log"]), logs
        with VehicleClient(31) as c:
            assert c.wait_for(lambda c: c.status is not None, 10)
            assert c.arm().result == Result.ACCEPTED
        p.send_signal(signal.SIGTERM)
        p.wait(timeout=30)
        assert p.returncode == 0
        assert wait(lambda: all(not os.path.exists(f"/proc/{pid}") or
                                Path(f"/proc/{pid}/stat").read_text().split()[2] == "Z" for pid in children), 10)
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(p.pid, signal.SIGKILL)
        subprocess.run(["pkill", "-9", "-f", "--", "--vehicle-id 3[01]"], capture_output=True)
        p.wait(timeout=10)


def read_lines(p: subprocess.Popen, timeout_s: float, until):
    """The process's output lines until until(lines so far) or timeout_s of wall time (not
    blocked by a silent process)."""
    got: list[str] = []
    buf = ""
    deadline = time.monotonic() + timeout_s
    fd = p.stdout.fileno()
    os.set_blocking(fd, False)
    while time.monotonic() < deadline and not until(got):
        r, _, _ = select.select([fd], [], [], 0.2)
        if not r:
            if p.poll() is not None:
                break
            continue
        chunk = os.read(fd, 65536).decode(errors="replace")
        if not chunk:
            break
        buf += chunk
        *done, buf = buf.split("\n")
        for ln in done:
            got.append(ln + "\n")
            yield ln + "\n"
