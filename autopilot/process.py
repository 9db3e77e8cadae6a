"""`tricopter-autopilot`: flight modes, references and the paper's controllers on the plant's time,
for a fleet of vehicles (one by default: --count).

It answers every message of plant states with one message of actuator commands (same sequence
number), so the plant can run in lockstep; each vehicle has its own node (parameters, modes,
failsafes, missions, status: autopilot/node.py). The control loop runs at the rate of the states
(1 kHz): the vectoring loops need >= 500 Hz for the paper's gains, and allocation and pose control
run in the same update at the same rate, because (8)'s output is what the VA loops track: holding
it for several VA periods would put a zero-order-hold lag inside the fastest loop.

Commands and setpoints are applied between states, on the state's simulated time; the failsafes
are autopilot/failsafe.py. This module is the wiring: the Zenoh session (opened first: the
autopilot is the fleet's router, and the others wait for it), the kernels (the ground ones
before the first state, the flight ones in the background: autopilot/kernels.py), the loop, and
:class:`autopilot.fleet.FleetExchange` with the vehicles' nodes between them.
"""

from __future__ import annotations

import argparse
import math
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING, cast

from autopilot.kernels import FLIGHT, HOLD, estimator_kernels
from autopilot.params import ParameterError, ParamStore
from tricopter_common.receiver import LoopReceiver
from tricopter_common.runtime import (
    StopFlag,
    add_fleet_args,
    add_realtime_arg,
    fleet_ids,
    fleet_name,
    open_session_realtime,
    realtime_loop,
    setup_logging,
    vehicle_log,
)
from tricopter_common.sensor_profile import add_sensor_args
from tricopter_common.transport import add_zenoh_args, options_from_args

if TYPE_CHECKING:
    from tricopter_common.runtime import Recorder

# Everything else (numpy, numba, scipy, the core: ~0.8 s of imports) is imported in main() once the
# Zenoh session is open, so that the vehicle's router is up at once for the plant, the bridge and
# the launcher, which connect to it.

PROGRESS_EVERY_S = 0.25


class FlightKernelLoader:
    """Loads the flight kernels without stopping the loop: from the cache in a thread, or, when a
    first start has to compile them, in a child process (``python -m tricopter_common.jit``: a
    compile holds the interpreter for seconds, a cache load only briefly), then from the cache."""

    def __init__(self, state, log) -> None:
        self.state, self.log = state, log
        self.child: subprocess.Popen | None = None
        self.stopping = False  # the process is stopping: a compiler it kills is not a failure
        self.thread = threading.Thread(target=self._run, name="flight-kernels", daemon=True)

    def start(self) -> None:
        self.thread.start()

    def _load_cached(self) -> bool:
        import scipy.spatial.transform  # noqa: F401  (the planner's input checks use it: imported here, off the loop)

        from tricopter_common import jit

        old = sys.getswitchinterval()
        sys.setswitchinterval(0.0002)  # the loop thread gets the interpreter back within 0.2 ms
        try:
            p = jit.load(FLIGHT, compile=False, progress=self._progress)
        finally:
            sys.setswitchinterval(old)
        return not p.missing

    def _progress(self, p) -> None:
        self.state.done, self.state.total = p.done, p.total

    def _run(self) -> None:
        from tricopter_common.messages import Kernels

        st = self.state
        try:
            if not self._load_cached():
                self.log.info("compiling the flight kernels in a child process (first start only)")
                st.compiling = True
                t0 = time.perf_counter()
                self.child = subprocess.Popen([sys.executable, "-m", "tricopter_common.jit", *HOLD, *FLIGHT],
                                              stdout=subprocess.PIPE, stdin=subprocess.DEVNULL, text=True)
                assert self.child.stdout is not None  # stdout=PIPE
                for line in self.child.stdout:  # "done total compiled name" per kernel
                    parts = line.split()
                    if len(parts) >= 3 and parts[0].isdigit() and parts[1].isdigit():
                        st.done, st.total = int(parts[0]), int(parts[1])
                rc = self.child.wait()
                st.compiling = False
                if rc != 0:
                    raise RuntimeError(f"the kernel compiler exited with {rc}")
                self.log.info("flight kernels compiled in %.1f s", time.perf_counter() - t0)
                if not self._load_cached():
                    raise RuntimeError("compiled, but not in the JIT cache (is NUMBA_CACHE_DIR writable?)")
            st.loaded |= Kernels.FLIGHT
            self.log.info("flight kernels loaded")
        except Exception as exc:  # reported to every flight command (FAILED) and in the log
            st.failed, st.compiling = str(exc)[:60], False
            if self.stopping:  # (Ctrl-C during a first start's compile)
                self.log.info("flight kernels: compile stopped (the next start compiles them)")
            else:
                self.log.error("flight kernels: %s", exc)

    def stop(self) -> None:
        self.stopping = True
        if self.child is not None and self.child.poll() is None:
            self.child.kill()
            self.child.wait()


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="tricopter-autopilot", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    add_fleet_args(p, "in this autopilot")
    p.add_argument("--preset", choices=("sitl", "paper"), default="sitl",
                   help="the autopilot's model: sitl (dissipative propellers) or paper (Section V, +1 spin)")
    p.add_argument("--model-errors", action="store_true",
                   help="apply Section V's parameter errors to the autopilot's model")
    p.add_argument("--rate", type=float, default=1000.0, help="control rate [Hz]; must match the plant's")
    p.add_argument("--params", default=None, metavar="JSON",
                   help="one vehicle's parameter file (read, and written on every set); its lists (mission, "
                        "geofence, rally points) next to it, <name>.lists.json")
    p.add_argument("--params-dir", default=None, metavar="DIR",
                   help="each vehicle's parameters and lists there: DIR/params-<id>.json, DIR/lists-<id>.json "
                        "(default: the per-user data directory's vehicle-<id>/params.json and lists.json)")
    p.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                   help="set a parameter at start, checked like a PARAM_SET (repeatable; saved to --params if given)")
    p.add_argument("--trajectory", choices=("paper-fig2",), default=None,
                   help="fly a scripted reference from t = 0 (armed, no checks): the paper scenario")
    p.add_argument("--duration", type=float, default=210.0, help="length of the --trajectory [s]")
    p.add_argument("--record", default=None, metavar="NPZ", help="write t, u, diagnostics of every update at exit")
    p.add_argument("--log-level", default="INFO")
    add_sensor_args(p)
    add_zenoh_args(p)
    add_realtime_arg(p)
    args = p.parse_args(argv)
    if not (math.isfinite(args.rate) and args.rate > 0):
        p.error(f"--rate must be finite and > 0, got {args.rate}")
    args.ids = fleet_ids(p, args)
    if args.params and args.count > 1:
        p.error("--params is one vehicle's file: a fleet takes --params-dir")
    return args


def store_paths(args: argparse.Namespace, vid: int) -> tuple[Path, Path]:
    """Where vehicle ``vid`` keeps its parameters and its lists (PX4's parameters and dataman): --params
    and its sibling <name>.lists.json, or --params-dir/params-<id>.json and lists-<id>.json, or by default
    the per-user data directory's vehicle-<id>/params.json and lists.json (tricopter_common/storage.py)."""
    if args.params:
        path = Path(args.params)
        return path, path.with_name(path.stem + ".lists.json")
    if args.params_dir:
        return Path(args.params_dir) / f"params-{vid}.json", Path(args.params_dir) / f"lists-{vid}.json"
    from tricopter_common import storage

    d = storage.vehicle_dir(storage.data_dir(), vid)
    return d / "params.json", d / "lists.json"


def load_params(args: argparse.Namespace, ids: list[int]) -> list[ParamStore]:
    """Each vehicle's parameters: its file (:func:`store_paths`), then the --param settings, checked
    like a PARAM_SET. Raises ParameterError."""
    stores = []
    for v in ids:
        params = ParamStore(store_paths(args, v)[0])
        for item in args.param:
            name, sep, value = item.partition("=")
            if not sep:
                raise ParameterError(f"--param {item!r}: expected NAME=VALUE")
            params.set(name.strip(), value.strip())
        stores.append(params)
    return stores


def vehicle_model(args: argparse.Namespace):
    """The autopilot's model of the vehicle: the preset's, with Section V's errors (--model-errors)."""
    from tricopter_common.params import paper_model_errors, paper_vehicle, sitl_vehicle

    truth = paper_vehicle() if args.preset == "paper" else sitl_vehicle()
    return truth.with_errors(paper_model_errors()) if args.model_errors else truth


def make_node(args: argparse.Namespace, session, log, v: int, params: ParamStore, model, kernels, suite):
    """Vehicle v's node (autopilot/node.py) with its core and its publishers; ``suite``: the sensors
    it flies on (None: the plant's truth)."""
    from autopilot.core import Autopilot
    from autopilot.lists import ListFile
    from autopilot.node import AutopilotNode, Outputs
    from tricopter_common import topics
    from tricopter_common.faults import profile_sensors
    from tricopter_common.messages import FlightMode
    from tricopter_common.params import GroundContact

    contact = GroundContact()
    ap = Autopilot(model, params, args.rate, contact.rest_height_m, contact.feet_b)
    if args.trajectory == "paper-fig2":
        from autopilot.trajectories import Figure8Roll, Tabulated

        ap.fm.trajectory = Tabulated.of(Figure8Roll(), args.duration, args.rate)
        ap.fm.mode = FlightMode.TRAJECTORY
        ap.fm.armed = True
    # the sensors a failure injection may stop: those that fly (plant/faults.py Sensor)
    ap.sensors = frozenset(int(s) for s in profile_sensors(suite)) if suite is not None else frozenset()
    pubs = [session.declare_publisher(t.key(v)) for t in (topics.STATUS, topics.REPLY, topics.PARAM)]
    pub_fault = session.declare_publisher(topics.FAULT.key(v))
    pub_lists = session.declare_publisher(topics.LISTS.key(v))
    pub_view = session.declare_publisher(topics.VIEW.key(v))
    node = AutopilotNode(v, ap, Outputs(*(p.put for p in pubs), fault=pub_fault.put, lists=pub_lists.put,
                                        view=pub_view.put),
                         time.perf_counter, vehicle_log(log, v, len(args.ids)), record=bool(args.record),
                         kernels=kernels, lists_file=ListFile(store_paths(args, v)[1]))
    node.restore_lists()  # the saved mission, geofence and rally points, checked as an upload
    return node


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    ids = args.ids
    first, n = ids[0], len(ids)
    log = setup_logging(fleet_name("autopilot", ids), args.log_level)
    try:
        stores = load_params(args, ids)
        from tricopter_common.sensor_params import SensorProfile, suite_from_args

        suite = suite_from_args(args)
    except ParameterError as exc:
        log.error("%s", exc)
        return 2
    on_sensors = suite.kind != SensorProfile.TRUTH
    stop = StopFlag()
    session, rt = open_session_realtime(options_from_args(args, first, "autopilot", count=n), log,
                                        lambda: bool(stop), args.realtime)
    if session is None:
        return 0
    import numpy as np

    from autopilot.fleet import FleetExchange, serve
    from autopilot.inputs import InputQueue
    from autopilot.node import KernelState
    from tricopter_common import jit, topics
    from tricopter_common.messages import Kernels
    from tricopter_common.runtime import quiet_gc, write_npz

    model, k = vehicle_model(args), KernelState()  # one kernel load for the fleet
    nodes = [make_node(args, session, log, v, params, model, k, suite if on_sensors else None)
             for v, params in zip(ids, stores, strict=True)]
    pub_act = session.declare_publisher(topics.ACTUATORS.key(first), express=True)
    fleet = FleetExchange(first, nodes, pub_act.put, log, readings=on_sensors)

    # Commands, setpoints, mission items and the link status queue up from now on (a request sent
    # while the kernels load is answered once they are in); the states only once the ground kernels
    # are in, since the plant starts its clock when the autopilot subscribes to them. The states are
    # read on the loop's thread (tricopter_common/receiver.py): no thread hand-off per period.
    inputs = InputQueue(session, ids, log)

    def publish_status() -> None:
        for node in nodes:
            node.publish_status()

    # The ground kernels now (the flight ones too for a scripted trajectory, which flies at once),
    # publishing the progress: the launcher shows it, and the bridge waits for Kernels.HOLD.
    last = [-1.0]

    def progress(p) -> None:
        k.done, k.total, k.compiling = p.done, p.total, p.compiled > 0
        if time.perf_counter() - last[0] >= PROGRESS_EVERY_S:
            last[0] = time.perf_counter()
            publish_status()

    # on sensors, the estimator answers the first reading (outdoors with its GNSS code)
    ground = (estimator_kernels(suite.has_gnss) if on_sensors else ()) + HOLD
    p = jit.load(ground + FLIGHT if args.trajectory else ground, progress=progress)
    k.compiling = False
    if p.compiled:
        log.info("compiled %d of %d kernels in %.1f s (first start only; later starts load them)", p.compiled,
                 p.total, p.seconds)
    k.loaded = Kernels.HOLD | (Kernels.FLIGHT if args.trajectory else Kernels(0))
    loader = None
    if not args.trajectory:
        loader = FlightKernelLoader(k, log)
        loader.start()
    publish_status()

    if on_sensors:  # each vehicle's estimator, and its estimate for the bridge; the truth is never read
        from autopilot.estimator import Estimator
        from tricopter_common.params import sitl_plant

        lim = sitl_plant().limits  # the SITL vehicle's gimbal motors (the paper's are unlimited)
        tau = lim.gimbal_torque_max_nm if args.preset == "sitl" and lim.enabled else float("inf")
        for node, v in zip(nodes, ids, strict=True):
            node.estimator = Estimator(suite, args.rate, model.g, model.J_p, torque_limit_nm=tau)
            node.out.estimate = session.declare_publisher(topics.ESTIMATE.key(v)).put
            node.out.est_status = session.declare_publisher(topics.EST_STATUS.key(v)).put
    x_key = (topics.SENSORS if on_sensors else topics.STATES).key(first)
    rx = LoopReceiver(session, x_key)
    log.info("vehicle%s %s: %s model%s, %g Hz; waiting for %s on %s", "s" if n > 1 else "",
             f"{first}-{ids[-1]}" if n > 1 else first, args.preset,
             " with Section V's errors" if args.model_errors else "", args.rate,
             f"{suite.profile} sensor readings" if on_sensors else "states", x_key)
    quiet_gc()
    if rt:
        realtime_loop(log)
    cpu0 = time.process_time()  # every thread of the process (Zenoh's too), for --record
    try:
        serve(rx, inputs, fleet, stop)
    finally:
        cpu_s = time.process_time() - cpu0
        log.info("stopping; %d messages dropped, %d stale states skipped", fleet.drops.total +
                 sum(nd.drops.total for nd in nodes), fleet.skipped)
        if loader is not None:
            loader.stop()
        if args.record:  # u (periods, vehicles, 9), aux (periods, vehicles, ...)
            recs = [cast("Recorder", nd.rec) for nd in nodes]  # record=bool(args.record): each node has one
            write_npz(args.record, t=recs[0].array("t"), u=np.stack([r.array("u") for r in recs], 1),
                      aux=np.stack([r.array("aux") for r in recs], 1), vehicle_ids=np.array(ids),
                      cpu_s=cpu_s)
        rx.close()
        inputs.close()
        session.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
