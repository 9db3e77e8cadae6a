"""Benchmark: what the live view (sitl/view/process.py, `tricopter-sitl --view`) costs the simulation.

Issue 26: "With a viewer connected, the lockstep speed and the fleet's real-time ratio within 5 % of
those without, interleaved in one bench run; the view's CPU at 10 vehicles in the report; the cold
start not slowed."

Each trial starts one autopilot, one plant and one bridge process for its vehicles (as the launcher
and bench/fleet_scale.py do), waits until they are ready, arms them and takes them off to a hover,
and measures over a window of wall time (--window, default 25 s) the simulated seconds per wall
second (each vehicle's telemetry t_ns against the wall clock; the fleet's is its slowest vehicle's,
as fleet_scale.py; the plant's own clock, from its PLANT_STATUS `rtf`, as a check). A trial "with
the view" also starts the view process once the vehicles are ready (as the launcher does) and
connects a viewer: tests/foxglove_ws_client.py's FoxgloveClient (foxglove.sdk.v1), subscribed to
every advertised channel, read on a thread of its own for the whole trial (frames counted, not
decoded). Trials without and with alternate (A B A B ...), for:

- N = 1 in lockstep (plant --speed 0): the lockstep speed;
- N = 10 paced at --speed 1 (fleet_scale.py's real-time runs): the fleet's real-time ratio and the
  missed deadlines (from the plant's --timing record);

and it prints per trial the rate, each process's CPU (utime + stime of every thread from /proc, in
% of one core), the view's CPU, the bytes/s the viewer received and the load average; then the
medians, the ratio with/without (of the medians, and of each adjacent pair) against the goal 0.95.

The cold start: `tricopter-sitl` (one vehicle and its bridge) launched with and without --view,
alternating, each with an empty JIT cache (NUMBA_CACHE_DIR) and its own data directory
(TRICOPTER_SITL_DATA_DIR), then warm (the cache a cold run filled): the times, from the command, of
its "ready to arm" and "flight kernels ready" lines and, with --view, of the view's WebSocket
answering. The view starts after ready, so "ready" should not move.

Loopback only; vehicle ids 200 ... (Zenoh 7650 ..., API ports 14740 ...); 199 for the launches (the
launcher takes ids < 200);
view ports 19000 ... . Every process started is stopped by its process group.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import re
import select
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests.foxglove_ws_client import OP_MESSAGE_DATA, FoxgloveClient  # noqa: E402
from tricopter_common import messages as msg  # noqa: E402
from tricopter_common import topics  # noqa: E402
from tricopter_common.lifetime import child_env  # noqa: E402
from tricopter_common.messages import Command, FlightMode, Kernels  # noqa: E402
from tricopter_common.transport import ZenohOptions, default_endpoint, open_session  # noqa: E402

FIRST = 200  # the trials' vehicle ids 200 ... (not the test suite's, not fleet_scale.py's 150 ...)
LAUNCH_VID = 199  # the cold-start launches' (the launcher takes ids < 200; the test suite uses none near it)
PORT0 = 19000  # the trials' view ports 19000 ..., the launches' 19100 ...
CLK = os.sysconf("SC_CLK_TCK")
GOAL = 0.95  # with / without


# --- processes --------------------------------------------------------------------------------------------

def cpu_s(pid: int) -> float:
    """User + system CPU seconds of a process (all its threads), from /proc; NaN once gone."""
    try:
        f = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(f[11]) + int(f[12])) / CLK
    except (OSError, IndexError):
        return float("nan")


def start_time(pid: int) -> int | None:
    try:
        return int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[19])
    except (OSError, IndexError):
        return None


def children_of(pid: int) -> list[tuple[int, int]]:
    """(pid, start time) of the direct children of pid, from /proc."""
    out = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            f = (d / "stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(f[1]) == pid:
            out.append((int(d.name), int(f[19])))
    return out


def stop_group(p: subprocess.Popen, timeout_s: float = 30.0) -> None:
    """SIGTERM to p's process group, SIGKILL to it after timeout_s; reaped."""
    if p.poll() is None:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(p.pid, signal.SIGTERM)
    with contextlib.suppress(subprocess.TimeoutExpired):
        p.wait(timeout_s)
    with contextlib.suppress(ProcessLookupError, PermissionError):  # the group, in case it left anything behind
        os.killpg(p.pid, signal.SIGKILL)
    p.wait()


@dataclass
class Procs:
    """The processes of one trial, each in its own process group, its output in d/<name>.log."""

    d: Path
    env: dict[str, str]
    procs: dict[str, subprocess.Popen] = field(default_factory=dict)

    def start(self, name: str, module: str, args: list[str]) -> subprocess.Popen:
        with open(self.d / f"{name}.log", "ab") as out:
            p = subprocess.Popen([sys.executable, "-m", module, *args], env=self.env, cwd=ROOT,
                                 start_new_session=True, stdin=subprocess.DEVNULL, stdout=out,
                                 stderr=subprocess.STDOUT)
        self.procs[name] = p
        return p

    def dead(self) -> list[str]:
        return [n for n, p in self.procs.items() if p.poll() is not None]

    def log(self, name: str) -> str:
        try:
            return (self.d / f"{name}.log").read_text(errors="replace")
        except OSError:
            return ""

    def logs(self) -> str:
        return "\n".join(f"--- {n}:\n{self.log(n)[-1500:]}" for n in self.procs)

    def stop(self) -> None:
        for p in self.procs.values():  # all at once: SIGTERM to every group, then wait
            if p.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(p.pid, signal.SIGTERM)
        for p in self.procs.values():
            stop_group(p)


# --- what the bench watches over Zenoh --------------------------------------------------------------------

@dataclass
class Watch:
    """One Zenoh session to the fleet's router: every vehicle's status and telemetry time, the plant's
    status (its sim time and rtf); commands to every vehicle. As bench/fleet_scale.py's FleetWatch."""

    ids: list[int]
    status: dict[int, dict] = field(default_factory=dict)
    t_ns: dict[int, int] = field(default_factory=dict)
    plant: tuple[int, float] | None = None  # the latest PLANT_STATUS of the first vehicle: (t_ns, rtf)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def open(self) -> None:
        self.session = open_session(ZenohOptions(connect=[default_endpoint(self.ids[0])], router_wait_s=60.0))
        s = self.session
        self.subs = [s.declare_subscriber(topics.STATUS.key(v), self._on_status) for v in self.ids]
        self.subs += [s.declare_subscriber(topics.TELEMETRY.key(v), self._on_tel) for v in self.ids]
        self.subs.append(s.declare_subscriber(topics.PLANT_STATUS.key(self.ids[0]), self._on_plant))
        self.pubs = {v: s.declare_publisher(topics.COMMAND.key(v)) for v in self.ids}
        self.rid = int(time.time()) % 100000 * 1000

    def _on_status(self, sample) -> None:
        try:
            h, r = msg.decode(sample.payload.to_bytes(), msg.Kind.STATUS)
        except msg.MessageError:
            return
        with self.lock:
            self.status[h.vehicle] = {n: r[n] for n in ("mode", "armed", "kernels", "state_age_s")}

    def _on_tel(self, sample) -> None:
        try:
            h = msg.decode_header(sample.payload.to_bytes(), msg.Kind.STATE)
        except msg.MessageError:
            return
        with self.lock:
            self.t_ns[h.vehicle] = h.t_ns

    def _on_plant(self, sample) -> None:
        try:
            h, r = msg.decode(sample.payload.to_bytes(), msg.Kind.PLANT_STATUS)
        except msg.MessageError:
            return
        if int(r["mode"]) in (int(msg.PlantMode.PACED), int(msg.PlantMode.LOCKSTEP)) and float(r["rtf"]) > 0:
            with self.lock:
                self.plant = (h.t_ns, float(r["rtf"]))

    def command(self, cmd: Command, *p: float) -> None:
        for v, pub in self.pubs.items():
            self.rid += 1
            pp = np.full(7, np.nan)
            pp[:len(p)] = p
            pub.put(msg.encode(msg.Kind.COMMAND, {"request_id": self.rid, "command": int(cmd), "params": pp},
                               seq=self.rid, t_ns=0, vehicle=v))

    def wait(self, pred, timeout: float, procs: Procs) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and not procs.dead():
            with self.lock:
                if len(self.status) == len(self.ids) and all(pred(self.status[v]) for v in self.ids):
                    return True
            time.sleep(0.05)
        return False

    def sim_times(self) -> dict[int, float]:
        with self.lock:
            return {v: self.t_ns.get(v, -1) * 1e-9 for v in self.ids}

    def plant_clock(self) -> tuple[float, float] | None:
        """(simulated s, the plant's wall s since its loop began) of its latest status."""
        with self.lock:
            if self.plant is None:
                return None
            t_ns, rtf = self.plant
        return t_ns * 1e-9, t_ns * 1e-9 / rtf

    def close(self) -> None:
        for s in getattr(self, "subs", []):
            s.undeclare()
        if getattr(self, "session", None) is not None:
            self.session.close()


# --- the viewer -------------------------------------------------------------------------------------------

class CountingClient(FoxgloveClient):
    """A FoxgloveClient that counts what it reads instead of keeping it (a trial's worth would fill
    memory): frames and bytes, per topic."""

    def __init__(self, *a, **kw) -> None:
        super().__init__(*a, **kw)
        self.count_lock = threading.Lock()
        self.n_bytes = 0
        self.n_frames = 0
        self.per_topic: dict[str, int] = {}

    def _handle_text(self, text: str) -> None:
        with self.count_lock:
            self.n_bytes += len(text)
            self.n_frames += 1
        super()._handle_text(text)

    def _handle_binary(self, data: bytes) -> None:
        with self.count_lock:
            self.n_bytes += len(data)
            self.n_frames += 1
            if data and data[0] == OP_MESSAGE_DATA and len(data) >= 5:
                cid = self.subscriptions.get(int.from_bytes(data[1:5], "little"))
                ch = self.channels.get(cid) if cid is not None else None
                if ch is not None:
                    self.per_topic[ch.topic] = self.per_topic.get(ch.topic, 0) + 1

    def counts(self) -> tuple[int, int, dict[str, int]]:
        with self.count_lock:
            return self.n_bytes, self.n_frames, dict(self.per_topic)


class Viewer:
    """A viewer connected to the view for the whole trial: subscribed to every channel the server
    advertises (later ones too), read on its own thread until stopped."""

    def __init__(self, port: int, ids: list[int]) -> None:
        self.url = f"ws://127.0.0.1:{port}"
        self.want = ["/tf", "/scene"] + [f"/vehicle_{v}/plot" for v in ids]
        self.client: CountingClient | None = None
        self.stop = threading.Event()
        self.error: str | None = None
        self.thread = threading.Thread(target=self._run, name="viewer", daemon=True)

    def connect(self, timeout_s: float, procs: Procs) -> None:
        deadline = time.monotonic() + timeout_s
        last = None
        for _ in range(1000):  # bounded; the deadline ends it first
            if time.monotonic() > deadline or "view" in procs.dead():
                break
            try:
                self.client = CountingClient(self.url, open_timeout_s=2.0)
                break
            except (OSError, TimeoutError, Exception) as exc:  # refused until the server listens
                last = exc
                time.sleep(0.2)
        if self.client is None:
            raise RuntimeError(f"the viewer could not connect to {self.url}: {last!r}\n{procs.logs()}")
        self.client.wait_for_topics(self.want, max(1.0, deadline - time.monotonic()))
        self.client.subscribe(list(self.client.channels))
        # every wanted channel has sent something before the trial goes on
        ok = self.client.wait_until(lambda: set(self.want) <= set(self.client.counts()[2]),
                                    max(1.0, deadline - time.monotonic()))
        if not ok:
            raise RuntimeError(f"the viewer got nothing on {sorted(set(self.want) - set(self.client.counts()[2]))}")
        self.thread.start()

    def _run(self) -> None:
        c = self.client
        assert c is not None
        for _ in range(10**9):  # bounded; stop ends it
            if self.stop.is_set():
                break
            try:
                c.poll(0.2)
                new = [cid for cid in c.channels if cid not in c.subscriptions.values()]
                if new:
                    c.subscribe(new)
            except Exception as exc:  # the connection closed under it: the trial reports it
                self.error = repr(exc)
                break

    def counts(self) -> tuple[int, int, dict[str, int]]:
        return self.client.counts() if self.client is not None else (0, 0, {})

    def close(self) -> None:
        self.stop.set()
        if self.thread.is_alive():
            self.thread.join(5.0)
        if self.client is not None:
            with contextlib.suppress(Exception):
                self.client.close()


# --- one trial ------------------------------------------------------------------------------------------

CONNECT_VIEWER = True  # --no-viewer: the view runs with nobody connected (what --view costs when no one looks)


def trial(n: int, speed: float, view: bool, port: int, window_s: float, settle_s: float, d: Path,
          sensors: str) -> dict:
    ids = list(range(FIRST, FIRST + n))
    d.mkdir(parents=True, exist_ok=True)
    procs = Procs(d, child_env(dict(os.environ, PYTHONPATH=str(ROOT))))  # they end with the bench
    common = ["--vehicle-id", str(FIRST), "--count", str(n), "--router-wait", "0"]
    sens = ["--sensors", sensors]
    timing = d / "timing.npz"
    w = Watch(ids)
    viewer = None
    load0 = os.getloadavg()[0]
    try:
        procs.start("autopilot", "autopilot.process", common + sens + ["--log-level", "WARNING"])
        procs.start("plant", "plant.process", common + sens + ["--speed", f"{speed:g}", "--wait-peer", "0",
                                                             "--log-level", "WARNING"]
                    + (["--timing", str(timing)] if speed > 0 else []))
        procs.start("bridge", "gcs_bridge.process", common + ["--log-level", "WARNING"])
        w.open()
        if not w.wait(lambda s: s["kernels"] & Kernels.FLIGHT and s["state_age_s"] < 0.5, 300, procs):
            raise RuntimeError(f"N={n}: not every vehicle came up\n{procs.logs()}")
        if view:  # as the launcher: the view once the vehicles are ready (sitl/launcher.py start_view)
            procs.start("view", "sitl.view.process", common + [
                "--view-port", str(port), "--view-host", "127.0.0.1", "--zenoh-connect", default_endpoint(FIRST),
                "--log-level", "INFO"])
            if CONNECT_VIEWER:
                viewer = Viewer(port, ids)
                viewer.connect(60.0, procs)
        w.command(Command.ARM, 0.0)
        if not w.wait(lambda s: s["armed"], 60, procs):
            raise RuntimeError(f"N={n}: not every vehicle armed\n{procs.logs()}")
        w.command(Command.TAKEOFF, 1.5)
        if not w.wait(lambda s: s["mode"] == FlightMode.HOLD, 600, procs):
            raise RuntimeError(f"N={n}: not every vehicle reached its hover\n{procs.logs()}")
        time.sleep(settle_s)
        pids = {name: p.pid for name, p in procs.procs.items()}
        b0 = viewer.counts() if viewer else (0, 0, {})
        t0, s0, pc0 = time.perf_counter(), w.sim_times(), w.plant_clock()
        c0 = {name: cpu_s(pid) for name, pid in pids.items()}
        me0 = time.process_time()
        end = t0 + window_s
        for _ in range(int(window_s / 0.25) + 10):  # bounded; the window ends it
            left = end - time.perf_counter()
            if left <= 0:
                break
            time.sleep(min(0.25, left))
            if procs.dead():
                raise RuntimeError(f"N={n}: {procs.dead()} exited during the window\n{procs.logs()}")
        t1, s1, pc1 = time.perf_counter(), w.sim_times(), w.plant_clock()
        c1 = {name: cpu_s(pid) for name, pid in pids.items()}
        me1 = time.process_time()
        b1 = viewer.counts() if viewer else (0, 0, {})
        if viewer is not None and viewer.error:
            raise RuntimeError(f"the viewer lost its connection: {viewer.error}")
    finally:
        if viewer is not None:
            viewer.close()
        w.close()
        procs.stop()
    wall = t1 - t0
    rates = {v: (s1[v] - s0[v]) / wall for v in ids}
    out = {"view": view, "rate": min(rates.values()), "rate_mean": statistics.fmean(rates.values()),
           "wall": wall, "load": load0,
           "cpu": {name: (c1[name] - c0[name]) / wall for name in pids},
           "bench_cpu": (me1 - me0) / wall,
           "rx_Bps": (b1[0] - b0[0]) / wall, "rx_fps": (b1[1] - b0[1]) / wall,
           "per_topic_hz": {t: (c - b0[2].get(t, 0)) / wall for t, c in b1[2].items()},
           "plant_clock": (pc1[0] - pc0[0]) / (pc1[1] - pc0[1]) if pc0 and pc1 and pc1[1] > pc0[1] else float("nan")}
    out["missed"] = 0
    if speed > 0 and timing.exists():  # as fleet_scale.py: periods run without their own command, in the window
        T = np.load(timing)
        k = np.arange(T["late"].size)
        in_window = (k * 1e-3 >= s0[ids[0]]) & (k * 1e-3 < s1[ids[0]])
        out["missed"] = int(np.count_nonzero(T["late"][in_window]))
    if view:
        m = re.search(r"stopped; (\d+) messages refused", procs.log("view"))
        out["view_drops"] = int(m.group(1)) if m else None
        bad = [ln for ln in procs.log("view").splitlines() if "Traceback" in ln or " ERROR " in ln]
        if bad:
            out["view_errors"] = bad[:3]
    return out


def series(label: str, n: int, speed: float, pairs: int, window_s: float, settle_s: float, sensors: str,
           port0: int, tmp: Path) -> tuple[list[dict], list[dict]]:
    """Alternating trials without / with the view; prints each as it ends."""
    what = "lockstep speed" if speed == 0 else "real-time ratio (slowest vehicle)"
    print(f"\n{label}: N = {n}, plant --speed {speed:g}; {what} in simulated s per wall s")
    names = ["plant", "autopilot", "bridge", "view"]
    print(f"  {'trial':>5} {'view':>4} {'sim s/wall s':>12} {'plant clock':>11} "
          + " ".join(f"{'CPU ' + nm:>13}" for nm in names)
          + f" {'CPU bench':>9} {'viewer rx':>11} {'frames/s':>8}" + (f" {'missed':>6}" if speed > 0 else "")
          + f" {'load':>5}")
    off, on = [], []
    k = 0
    for _ in range(pairs):
        for view in (False, True):
            k += 1
            r = trial(n, speed, view, port0 + k, window_s, settle_s, tmp / f"{label}-{k}", sensors)
            (on if view else off).append(r)
            cpus = " ".join(f"{r['cpu'][nm]:>12.1%} " if nm in r["cpu"] else f"{'-':>13}" for nm in names)
            rx = f"{r['rx_Bps'] / 1e3:>7.0f} kB/s" if view else f"{'-':>11}"
            fps = f"{r['rx_fps']:>8.0f}" if view else f"{'-':>8}"
            print(f"  {k:>5} {'on' if view else 'off':>4} {r['rate']:>12.3f} {r['plant_clock']:>11.3f} {cpus} "
                  f"{r['bench_cpu']:>9.1%} {rx} {fps}" + (f" {r['missed']:>6d}" if speed > 0 else "")
                  + f" {r['load']:>5.2f}", flush=True)
            if view and (r.get("view_drops") or r.get("view_errors")):
                print(f"        view: messages refused = {r.get('view_drops')}"
                      + (f"; errors {r['view_errors']}" if r.get("view_errors") else ""))
    return off, on


def summarize(label: str, off: list[dict], on: list[dict], what: str) -> dict:
    m_off = statistics.median(r["rate"] for r in off)
    m_on = statistics.median(r["rate"] for r in on)
    ratio = m_on / m_off
    pair = [b["rate"] / a["rate"] for a, b in zip(off, on, strict=True)]
    pc_off = statistics.median(r["plant_clock"] for r in off)
    pc_on = statistics.median(r["plant_clock"] for r in on)
    met = ratio >= GOAL
    viewer = " and a viewer" if CONNECT_VIEWER else " (no viewer)"
    print(f"  {label} {what}: median without the view {m_off:.3f}, with the view{viewer} {m_on:.3f}; "
          f"ratio with/without {ratio:.3f} (pairs: {', '.join(f'{x:.3f}' for x in pair)}; median "
          f"{statistics.median(pair):.3f}); goal >= {GOAL}: {'met' if met else 'NOT met'}")
    print(f"    the plant's own clock: {pc_off:.3f} / {pc_on:.3f} = {pc_on / pc_off:.3f}")
    for nm in ("plant", "autopilot", "bridge"):
        a = statistics.median(r["cpu"][nm] for r in off)
        b = statistics.median(r["cpu"][nm] for r in on)
        print(f"    CPU {nm}: {a:.1%} without, {b:.1%} with ({b - a:+.1%} of a core)")
    vcpu = statistics.median(r["cpu"]["view"] for r in on)
    bc_a = statistics.median(r["bench_cpu"] for r in off)
    bc_b = statistics.median(r["bench_cpu"] for r in on)
    rx = statistics.median(r["rx_Bps"] for r in on)
    fps = statistics.median(r["rx_fps"] for r in on)
    print(f"    CPU of the view process: median {vcpu:.1%} of one core; the viewer (this bench's process): "
          f"{bc_a:.1%} without, {bc_b:.1%} with; the viewer received a median {rx / 1e3:.0f} kB/s in {fps:.0f} "
          f"frames/s")
    hz = on[-1]["per_topic_hz"]
    if hz:
        plots = [f for t, f in hz.items() if t.endswith("/plot")]
        rest = {t: f for t, f in hz.items() if not t.endswith("/plot")}
        print("    messages/s the viewer received in the last trial's window: "
              + ", ".join(f"{t} {f:.1f}" for t, f in sorted(rest.items()))
              + (f", {len(plots)} plot channels {min(plots):.1f} ... {max(plots):.1f} each" if plots else ""))
    return {"label": f"{label} {what}", "median_without": m_off, "median_with": m_on, "ratio": ratio, "pairs": pair,
            "pairs_median": statistics.median(pair), "view_cpu": vcpu, "viewer_cpu_with": bc_b, "met": met,
            "viewer": CONNECT_VIEWER}


# --- the cold start ---------------------------------------------------------------------------------------

def _note_lines(out: str, r: dict, now: float, view_port: int | None) -> None:
    """launch()'s times (now, from its command) of the lines in out not yet seen: "ready to arm" (and
    "flight kernels ready", on that line or after it) and with --view "live view:"."""
    m = re.search(r"ready to arm after ([0-9.]+) s(.*)\n", out)
    if m and r["ready"] is None:
        r["ready"] = now
        if "still compiling" not in m.group(2) and "loading" not in m.group(2):
            r["flight"] = now
    if r["flight"] is None and re.search(r"flight kernels ready after", out):
        r["flight"] = now
    if view_port is not None and r["view_line"] is None and "live view: ws://" in out:
        r["view_line"] = now


def _try_view(r: dict, view_port: int | None, t0: float, next_try: float) -> float:
    """One connection to the view: its server info in 2 s sets r["view_ws"] (from t0); returns when
    to try again (0.1 s from now if it is not listening yet)."""
    try:
        with FoxgloveClient(f"ws://127.0.0.1:{view_port}", open_timeout_s=1.0) as c:
            if c.wait_until(lambda c=c: c.received.server_info is not None, 2.0):
                r["view_ws"] = time.monotonic() - t0
    except Exception:  # not listening yet
        next_try = time.monotonic() + 0.1
    return next_try


def _stop_launch(p: subprocess.Popen, kids: list[tuple[int, int]]) -> str:
    """Stops a launch (SIGTERM, SIGKILL after 30 s) and the launcher's children (their own groups) that
    outlived it; returns the rest of its output."""
    rest = ""
    if p.poll() is None:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(p.pid, signal.SIGTERM)
    try:
        rest = p.communicate(timeout=30)[0].decode(errors="replace")
    except subprocess.TimeoutExpired:
        os.killpg(p.pid, signal.SIGKILL)
        p.wait()
    for pid, st in kids:  # the launcher's children (their own groups): gone with it, or stopped here
        if start_time(pid) == st:
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(pid, signal.SIGKILL)
    return rest


def launch(cache_dir: str, data_dir: str, view_port: int | None, timeout_s: float = 300.0) -> dict:
    """One `tricopter-sitl` launch (vehicle LAUNCH_VID and its bridge): from the command, its "ready to arm" and
    "flight kernels ready" lines, and with --view its "live view:" line and the WebSocket answering."""
    env = child_env(dict(os.environ, PYTHONPATH=str(ROOT), NUMBA_CACHE_DIR=cache_dir, TRICOPTER_SITL_DATA_DIR=data_dir))
    env.pop("PYTHONDONTWRITEBYTECODE", None)  # as a user's (bench/launch_ready.py)
    argv = [sys.executable, "-m", "sitl.launcher", "--vehicle-id", str(LAUNCH_VID), "--log-level", "WARNING"]
    if view_port is not None:
        argv += ["--view", str(view_port)]
    t0 = time.monotonic()
    p = subprocess.Popen(argv, env=env, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                         start_new_session=True)
    out, r = "", {"ready": None, "flight": None, "view_line": None, "view_ws": None}
    kids: list[tuple[int, int]] = []
    deadline = time.monotonic() + timeout_s
    next_try = 0.0
    try:
        fd = p.stdout.fileno()
        os.set_blocking(fd, False)
        for _ in range(int(timeout_s / 0.05) + 100):  # bounded; the deadline ends it first
            if time.monotonic() > deadline or p.poll() is not None:
                break
            if select.select([fd], [], [], 0.05)[0]:
                with contextlib.suppress(BlockingIOError):
                    out += os.read(fd, 65536).decode(errors="replace")
            _note_lines(out, r, time.monotonic() - t0, view_port)
            if r["view_line"] is not None and r["view_ws"] is None and time.monotonic() > next_try:
                next_try = _try_view(r, view_port, t0, next_try)
            if r["ready"] is not None and not kids:
                kids = children_of(p.pid)
            if r["ready"] is not None and r["flight"] is not None and (view_port is None or r["view_ws"] is not None):
                break
        if r["ready"] is None:
            raise RuntimeError(f"the launcher never reported ready:\n{out[-3000:]}")
        if view_port is not None and r["view_ws"] is None:
            raise RuntimeError(f"the view never answered on {view_port}:\n{out[-3000:]}")
    finally:
        out += _stop_launch(p, kids)
    if p.returncode != 0 or "Traceback" in out:
        raise RuntimeError(f"the launcher exited {p.returncode}:\n{out[-3000:]}")
    return r


def cold_start(cold: int, warm: int, tmp: Path) -> None:
    print(f"\ncold start: `tricopter-sitl --vehicle-id {LAUNCH_VID}` (one vehicle, its bridge, the flight logger) "
          "without / with --view, alternating; seconds from the command")
    runs: dict[tuple[str, bool], list[dict]] = {}
    warm_dir = None
    port = PORT0 + 100
    for kind, count in (("cold", cold), ("warm", warm)):
        for i in range(count):
            for view in (False, True):
                port += 1
                if kind == "cold":
                    cache = tempfile.mkdtemp(prefix="numba-cold-", dir=tmp)
                    if warm_dir is None:
                        warm_dir = cache
                else:
                    cache = warm_dir or tempfile.mkdtemp(prefix="numba-warm-", dir=tmp)
                data = tempfile.mkdtemp(prefix="data-", dir=tmp)
                load = os.getloadavg()[0]
                r = launch(cache, data, port if view else None)
                shutil.rmtree(data, ignore_errors=True)
                if kind == "cold" and cache != warm_dir:
                    shutil.rmtree(cache, ignore_errors=True)
                runs.setdefault((kind, view), []).append(r)
                extra = (f", live view line {r['view_line']:.2f} s, WebSocket answering {r['view_ws']:.2f} s"
                         if view else "")
                print(f"  {kind} {i + 1} {'with --view   ' if view else 'without --view'}: ready to arm "
                      f"{r['ready']:.2f} s, flight kernels {r['flight']:.2f} s{extra} (load {load:.2f})", flush=True)
    for kind in ("cold", "warm"):
        if (kind, False) not in runs:
            continue
        a, b = runs[(kind, False)], runs[(kind, True)]
        for key, name in (("ready", "ready to arm"), ("flight", "flight kernels ready")):
            ma = statistics.median(r[key] for r in a)
            mb = statistics.median(r[key] for r in b)
            print(f"  {kind} {name}: median {ma:.2f} s without, {mb:.2f} s with --view: ratio {mb / ma:.3f}")
        print(f"  {kind}: the view answering (WebSocket serverInfo) a median "
              f"{statistics.median(r['view_ws'] for r in b):.2f} s from the command, "
              f"{statistics.median(r['view_ws'] - r['ready'] for r in b):.2f} s after ready")
    if warm_dir:
        shutil.rmtree(warm_dir, ignore_errors=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--window", type=float, default=25.0, help="wall seconds measured per trial (default 25)")
    ap.add_argument("--settle", type=float, default=2.0, help="wall seconds of hover before each window (default 2)")
    ap.add_argument("--pairs", type=int, default=3, help="trials without / with the view, alternating (default 3)")
    ap.add_argument("--fleet", type=int, default=10, help="the fleet's size (default 10)")
    ap.add_argument("--fleet-speed", type=float, default=1.0, help="the fleet's --speed (default 1: real time)")
    ap.add_argument("--cold", type=int, default=2, help="cold launches each without / with --view (default 2)")
    ap.add_argument("--warm", type=int, default=2, help="warm launches each without / with --view (default 2)")
    ap.add_argument("--sensors", choices=("indoor", "truth"), default="indoor",
                    help="what the autopilots fly on (default indoor, tricopter-sitl's default)")
    ap.add_argument("--skip", default="", help="comma-separated parts to skip: lockstep, fleet, cold")
    ap.add_argument("--no-viewer", action="store_true",
                    help="the trials with the view connect no viewer (the view's cost when nobody looks)")
    ap.add_argument("--no-save", dest="save", action="store_false",
                    help="do not write bench/results/view_overhead.json (default: write it)")
    args = ap.parse_args()
    global CONNECT_VIEWER
    CONNECT_VIEWER = not args.no_viewer
    skip = set(filter(None, args.skip.split(",")))
    la = os.getloadavg()
    print(f"view overhead (issue 26): {os.cpu_count()} CPUs, load average {la[0]:.2f} {la[1]:.2f} {la[2]:.2f} "
          f"at the start; {args.pairs} pairs of trials, {args.window:g} s window each after a {args.settle:g} s "
          f"hover; the viewer: tests/foxglove_ws_client.py, every channel subscribed, frames read and counted")
    t_start = time.monotonic()
    verdict = []
    with tempfile.TemporaryDirectory(prefix="view-overhead-") as d:
        tmp = Path(d)
        res = {}
        if "lockstep" not in skip:
            res["lockstep"] = series("lockstep", 1, 0.0, args.pairs, args.window, args.settle, args.sensors,
                                     PORT0, tmp)
        if "fleet" not in skip:
            res["fleet"] = series("fleet", args.fleet, args.fleet_speed, args.pairs, args.window, args.settle,
                                  args.sensors, PORT0 + 50, tmp)
        if "cold" not in skip:
            try:
                cold_start(args.cold, args.warm, tmp)
            except RuntimeError as exc:  # the trials' summary below still prints
                print(f"  the cold start failed: {exc}")
        print("\nsummary:")
        if "lockstep" in res:
            verdict.append(summarize("N=1 lockstep", *res["lockstep"], "speed"))
        if "fleet" in res:
            verdict.append(summarize(f"N={args.fleet} at --speed {args.fleet_speed:g}", *res["fleet"],
                                     "real-time ratio"))
            missed = [r["missed"] for r in res["fleet"][0]], [r["missed"] for r in res["fleet"][1]]
            print(f"    missed deadlines per trial: without {missed[0]}, with {missed[1]}")
    la = os.getloadavg()
    met = [c["met"] for c in verdict]
    print(f"load average at the end {la[0]:.2f} {la[1]:.2f} {la[2]:.2f}; {time.monotonic() - t_start:.0f} s in all; "
          f"goal (with/without >= {GOAL}): {'met' if met and all(met) else 'NOT met' if met else '-'}")
    if verdict and args.save and CONNECT_VIEWER:  # the docs' table is the one with a viewer
        from bench import results

        path = results.write("view_overhead", {"cases": verdict, "pairs": args.pairs, "window_s": args.window,
                                               "goal": GOAL})
        print(f"wrote {path} (python -m bench.results puts it in the docs)")


if __name__ == "__main__":
    main()
