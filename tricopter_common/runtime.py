"""Process scaffolding shared by the SITL processes: logging and clean signal handling."""

from __future__ import annotations

import logging
import os
import signal
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike

from tricopter_common.lifetime import exit_with_parent


def setup_logging(name: str, level: str = "INFO") -> logging.Logger:
    logging.basicConfig(level=getattr(logging, level.upper(), logging.INFO),
                        format=f"%(asctime)s.%(msecs)03d {name} %(levelname)s %(message)s", datefmt="%H:%M:%S")
    return logging.getLogger(name)


class StopFlag:
    """Set by SIGINT/SIGTERM; loops poll it (their blocking waits are bounded)."""

    def __init__(self) -> None:
        self.event = threading.Event()
        for s in (signal.SIGINT, signal.SIGTERM):
            signal.signal(s, self._handler)
        exit_with_parent()  # a parent that asked (tricopter_common/lifetime.py): its death is a SIGTERM

    def _handler(self, signum, frame) -> None:  # noqa: ARG002
        self.event.set()

    def __bool__(self) -> bool:
        return self.event.is_set()


def quiet_gc() -> None:
    """For the 1 kHz loops: move everything allocated at start-up out of the collector's sight
    and collect the young generation less often, so collections stay short (they were the
    multi-millisecond stalls of the real-time loop)."""
    import gc

    gc.collect()
    gc.freeze()
    gc.set_threshold(50_000, 50, 100)


RT_PRIORITY = 10  # SCHED_FIFO priority of the 1 kHz loops (1 lowest .. 99; the kernel's own threads are 50)


def add_realtime_arg(p) -> None:
    p.add_argument("--realtime", action="store_true",
                   help="paced runs: the 1 kHz loop and Zenoh's threads under SCHED_FIFO (needs root, CAP_SYS_NICE "
                        "or an rtprio limit); without it, the scheduler's latency is most of the loop's jitter")


def realtime_thread(on: bool) -> str:
    """The calling thread under SCHED_FIFO at RT_PRIORITY (on) or the normal scheduler (off); ''
    if done, else why not. Linux applies it to this thread alone, and threads it starts later
    inherit it: the processes turn it on before they open Zenoh (so that Zenoh's network threads
    run at real-time priority too), off while their kernels load (a first start's compile at
    real-time priority would starve the other processes' start, and the threads started then,
    such as the one that starts the flight kernels' compiler, stay normal), and on for the loop.
    Measured (bench/realtime_jitter.py): the late wake-ups and late commands behind the p99 were
    the normal scheduler's latency on a busy 2-core machine."""
    try:
        if on:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(RT_PRIORITY))
        else:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except (OSError, AttributeError) as exc:
        return (f"SCHED_FIFO not permitted ({exc}): run as root, grant CAP_SYS_NICE, or raise the rtprio limit "
                "(/etc/security/limits.conf)")
    return ""


BACKGROUND_NICE = 10  # where SCHED_IDLE is refused: CFS weight 110 against 1024 at nice 0


def background_priority() -> str:
    """The calling thread under SCHED_IDLE, for a best-effort process whose work may wait or be dropped
    (the live view): a simulation thread that wakes preempts it at once. Nice alone does not do that:
    the kernel's EEVDF scheduler lets a running task finish its slice (run to parity), so a 1 kHz
    lockstep round trip waited behind the view's slices (lockstep 12 % slower with a viewer, nice 10).
    Where SCHED_IDLE is refused, nice BACKGROUND_NICE. Call it first in main(): Linux sets both per
    thread, and only the threads started after it inherit them (Zenoh's, the SDK's server). '' if
    done, else why not (never raised: an unprivileged process may always lower its own priority, but
    a container's seccomp profile might refuse)."""
    why = ""
    try:
        os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
        return ""
    except (OSError, AttributeError) as exc:
        why = f"SCHED_IDLE not set ({exc}); "
    try:
        os.setpriority(os.PRIO_PROCESS, 0, max(os.getpriority(os.PRIO_PROCESS, 0), BACKGROUND_NICE))
    except (OSError, AttributeError) as exc:
        return f"{why}nice {BACKGROUND_NICE} not set ({exc})"
    return f"{why}nice {BACKGROUND_NICE} instead"


def open_session_realtime(opts, log, stop, realtime: bool):
    """``transport.open_session``, and with ``realtime`` the calling thread under SCHED_FIFO while
    Zenoh starts its threads, which inherit it, then back to normal while the caller loads its
    kernels (:func:`realtime_thread`). Returns (the session or None, whether real time took);
    start the loop with :func:`realtime_loop`."""
    from tricopter_common.transport import open_session

    why = realtime_thread(True) if realtime else ""
    if why:
        log.warning("--realtime: %s; the loop runs under the normal scheduler", why)
    try:
        return open_session(opts, log, stop=stop), realtime and not why
    finally:
        if realtime and not why:
            realtime_thread(False)


def realtime_loop(log) -> None:
    """The loop's thread back under SCHED_FIFO (after :func:`open_session_realtime` took)."""
    realtime_thread(True)
    log.info("--realtime: the loop and Zenoh's threads run under SCHED_FIFO, priority %d", RT_PRIORITY)


def sleep_until(deadline: float, spin_s: float = 0.0002) -> None:
    """Sleep to `deadline` (perf_counter seconds): coarse sleep, then a short spin for accuracy."""
    while True:
        left = deadline - time.perf_counter()
        if left <= 0:
            return
        if left > spin_s:
            time.sleep(left - spin_s)


def write_npz(path: str | Path, **arrays: ArrayLike) -> None:
    """Atomic .npz write (temp file in the same folder, then rename)."""
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=".rec-", suffix=".npz", dir=out.parent)
    os.close(fd)
    try:
        np.savez(tmp, **arrays)  # pyright: ignore[reportArgumentType]  # arrays only, none named allow_pickle
        os.replace(tmp, out)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


class Recorder:
    """A --record of the 1 kHz loops: one row per period, its fields of fixed shapes (``name=shape``),
    written in place into preallocated blocks. No allocation per period (a block every BLOCK
    periods), and nothing per period for the collector to walk."""

    BLOCK = 16384  # periods per block (16 s at 1 kHz)

    def __init__(self, block: int = BLOCK, **shapes: tuple[int, ...]) -> None:
        self.block = block
        self.shapes = shapes
        self._blocks: dict[str, list[np.ndarray]] = {k: [] for k in shapes}
        self._rows: tuple[np.ndarray, ...] = ()
        self._row = block  # the current block is full: the first append makes one
        self.n = 0

    def append(self, *values) -> None:
        """One period's values, in the order of the fields (copied: the caller may reuse its buffers)."""
        if self._row == self.block:
            for k, shape in self.shapes.items():
                self._blocks[k].append(np.empty((self.block, *shape)))
            self._rows = tuple(b[-1] for b in self._blocks.values())
            self._row = 0
        r = self._row
        for block, v in zip(self._rows, values, strict=True):
            block[r] = v
        self._row = r + 1
        self.n += 1

    def array(self, name: str) -> np.ndarray:
        """Every period's values of one field, (periods, *shape)."""
        blocks = self._blocks[name]
        if not blocks:
            return np.empty((0, *self.shapes[name]))
        return np.concatenate(blocks)[:self.n]


MAX_FLEET = 1024  # vehicles per process (messages.MAX_BATCH records per exchange)


def add_fleet_args(p, what: str) -> None:
    """--vehicle-id and --count: the vehicles a process serves (a fleet; one by default)."""
    p.add_argument("--vehicle-id", type=int, default=0, help="the (first) vehicle's id")
    p.add_argument("--count", type=int, default=1, help=f"vehicles {what}: ids vehicle-id ... (default 1)")


def fleet_ids(p, args) -> list[int]:
    """The fleet's vehicle ids, checked (argparse error otherwise)."""
    if not 1 <= args.count <= MAX_FLEET or args.vehicle_id < 0:
        p.error(f"--count must be in [1, {MAX_FLEET}] and --vehicle-id >= 0")
    return list(range(args.vehicle_id, args.vehicle_id + args.count))


def fleet_name(role: str, ids: list[int]) -> str:
    """How a process names itself in its log: plant[0], autopilot[3-5]."""
    return f"{role}[{ids[0]}]" if len(ids) == 1 else f"{role}[{ids[0]}-{ids[-1]}]"


class _VehicleLog(logging.LoggerAdapter):
    def process(self, msg, kwargs):
        assert self.extra is not None  # vehicle_log gives it
        return f"vehicle {self.extra['vehicle']}: {msg}", kwargs


def vehicle_log(log: logging.Logger, vehicle_id: int, fleet_size: int) -> logging.Logger | logging.LoggerAdapter:
    """The logger of one vehicle of a fleet: its lines say which vehicle (alone: the process's own)."""
    return log if fleet_size == 1 else _VehicleLog(log, {"vehicle": vehicle_id})
