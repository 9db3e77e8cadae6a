"""Benchmark: the plant-autopilot exchange over Zenoh, receive styles x transports x payload sizes.

One 1 kHz lockstep period is: the plant publishes a STATE (400 B per vehicle; a fleet of N sends one
N x 400 B message) and waits for the autopilot's ACTUATOR command (104 B per vehicle). This bench
measures that round trip between this process (the "plant" side: a Zenoh client, like the plant)
and echo processes it starts (the "autopilot" side: a Zenoh router listening on the endpoint, like
the autopilot), for

* receive styles, named ping/echo (the pinging side's, then the echo side's):
  queue      subscriber callback -> queue.SimpleQueue -> loop thread get(timeout) (today's plant and
             autopilot: both sides wait on their loop thread)
  fifo       declare_subscriber(key, zenoh.handlers.FifoChannel(16)), blocking recv() on the loop thread
             (the echo answers from its loop thread, as the autopilot computes there)
  cb         the echo answers inside a plain Python callback (declare_subscriber(key, function):
             zenoh runs it on a Python thread of its own; lockstep_rtf.py's bare round trip is queue/cb)
  cbdirect   the echo answers inside zenoh.handlers.Callback(f, indirect=False): run on the Zenoh
             network thread itself, no thread hand-off (unstable API)
  direct     the pinging side's Callback(f, indirect=False) -> SimpleQueue -> get(timeout)
  query      Session.declare_querier(...).get(payload=...) -> reply channel recv() against a
             queryable answering in its callback (query/queryable)
* transports: tcp/127.0.0.1 (today), unixsock-stream/<path>, with transport/unicast/lowlatency on
  ("-ll", today) or off (TCP only: "tcp-qos"); shared memory as configured by default ("auto": Zenoh 1.x puts
  messages >= transport/shared_memory/transport_optimization/message_size_threshold = 3072 B into
  SHM by itself), disabled ("shmoff"), threshold lowered to 64 B ("shmall") or explicit
  zenoh.shm.ShmProvider buffers written by both sides every period ("shmalloc")
* payloads of 1, 10 and 30 vehicles (400/104, 4000/1040, 12000/3120 B).

The configurations are interleaved: every round runs every configuration once (2000 round trips
after a 100 round-trip warm-up, by default) in a shuffled order, so that the drift of a loaded host
hits them all alike; the ratios are the meaningful figures. Then, in-process, the Python cost of our
own encode/decode and of the payload copies, and a recommendation.

Every wait is bounded (queue timeouts, querier timeout, a watchdog that wakes a blocked
FifoChannel.recv() with a session-local sample), the echo processes run in their own process groups
and are always stopped (they also exit when their stdin closes). Loopback only: TCP ports 7490-7494,
Unix sockets under a tempfile.mkdtemp() directory that is removed at the end.
"""

from __future__ import annotations

import argparse
import gc
import json
import math
import os
import queue
import random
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

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from tricopter_common import messages as msg  # noqa: E402
from tricopter_common.transport import ZenohOptions  # noqa: E402

STATE_B = msg.SIZES[msg.Kind.STATE]  # 400
ACT_B = msg.SIZES[msg.Kind.ACTUATOR]  # 104
FLEETS = [(n, n * STATE_B, n * ACT_B) for n in (1, 10, 30)]  # vehicles, out bytes, back bytes
WAIT_S = 2.0  # the bound of one wait for an answer
POOL_BYTES = 16 << 20  # explicit SHM provider pool
ECHO_LIFETIME_S = 900.0  # an echo process never outlives this, whatever happens to the bench
SHM_THRESHOLD_KEY = "transport/shared_memory/transport_optimization/message_size_threshold"


@dataclass(frozen=True)
class Transport:
    name: str
    link: str  # "tcp" or "unix"
    lowlatency: bool
    shm: str  # "auto" (Zenoh's default), "off", "all" (threshold 64 B), "alloc" (explicit ShmProvider buffers)
    port: int = 0

    def endpoint(self, sockdir: str) -> str:
        if self.link == "tcp":
            return f"tcp/127.0.0.1:{self.port}"
        return f"unixsock-stream/{os.path.join(sockdir, self.name + '.sock')}"

    def entries(self) -> list[tuple[str, str]]:
        """Config keys inserted (both sides) on top of ZenohOptions.build()."""
        if self.shm == "off":
            return [("transport/shared_memory/enabled", "false")]
        if self.shm == "all":
            return [(SHM_THRESHOLD_KEY, "64")]
        return []


TRANSPORTS = [
    Transport("tcp-ll", "tcp", True, "auto", 7490),  # today's ZenohOptions
    Transport("tcp-qos", "tcp", False, "auto", 7491),
    Transport("unix-ll", "unix", True, "auto"),
    Transport("tcp-ll-shmoff", "tcp", True, "off", 7492),
    Transport("tcp-ll-shmall", "tcp", True, "all", 7493),
    Transport("tcp-ll-shmalloc", "tcp", True, "alloc", 7494),
]
BASE = "tcp-ll"
TODAY = "queue/queue"  # what the plant and the autopilot do today
# every style pair on today's transport; a few on every transport
# every style pair on today's transport: the pinging side's style with the echo's fixed (x/fifo), the echo's
# with the pinging side's fixed (fifo/x), today's, lockstep_rtf.py's bare round trip and a query; today's and
# fifo/fifo on the other transports (fifo/fifo only on the SHM variants, to keep the run under ~3 minutes)
STYLE_PAIRS = ["queue/queue", "queue/cb", "queue/fifo", "direct/fifo", "fifo/fifo", "fifo/queue", "fifo/cb",
               "fifo/cbdirect", "query/queryable"]
TRANSPORT_PAIRS = ["queue/queue", "fifo/fifo"]
LOOP_ECHO = ("queue", "fifo")  # echo styles where the answer is made on the echo's loop thread
DESCRIBE = {"queue": "callback -> SimpleQueue -> get(timeout) on the loop thread",
            "fifo": "FifoChannel(16).recv() on the loop thread",
            "direct": "Callback(f, indirect=False) -> SimpleQueue -> get(timeout)",
            "cb": "answer inside the subscriber callback", "cbdirect": "answer inside Callback(f, indirect=False)",
            "query": "Querier.get(payload=...).recv()", "queryable": "answer inside the queryable callback"}


def pairs_for(t: Transport) -> list[str]:
    if t.name == BASE:
        return STYLE_PAIRS
    return ["fifo/fifo"] if t.shm in ("all", "alloc") else TRANSPORT_PAIRS


def key_base(pair: str) -> str:
    return "bench/x/" + pair.replace("/", "-")


# ---------------------------------------------------------------------------------------------
# the echo process (the autopilot side: router)


def _echo_queue_loop(q: queue.SimpleQueue, put, answer, stop: threading.Event) -> None:
    get = q.get
    while not stop.is_set():
        try:
            b = get(True, 0.2)
        except queue.Empty:
            continue
        put(answer(len(b)))


def _echo_fifo_loop(sub, put, answer, stop: threading.Event, zerror) -> None:
    recv = sub.recv
    while not stop.is_set():
        try:
            smp = recv()  # woken by session.close() at the end (raises ZError)
        except zerror:
            return
        put(answer(len(smp.payload.to_bytes())))


def _declare_echo(session, pair: str, answer, stop: threading.Event, keep: list,
                  threads: list[threading.Thread]) -> None:
    """One pair's echo on this side, in its style (the pair's second part): what must stay declared is
    appended to keep, the threads to start (not started) to threads."""
    import zenoh

    echo_style = pair.split("/")[1]
    base = key_base(pair)
    if echo_style == "queryable":
        def on_query(query, answer=answer):
            p = query.payload
            query.reply(query.key_expr, answer(len(p.to_bytes()) if p is not None else 0))
        keep.append(session.declare_queryable(base + "/ping", on_query))
        return
    pub = session.declare_publisher(base + "/pong", express=True)
    keep.append(pub)
    if echo_style in ("cb", "cbdirect"):
        def on_sample(smp, put=pub.put, answer=answer):
            put(answer(len(smp.payload.to_bytes())))
        handler = on_sample if echo_style == "cb" else zenoh.handlers.Callback(on_sample, indirect=False)
        keep.append(session.declare_subscriber(base + "/ping", handler))
    elif echo_style == "queue":
        q: queue.SimpleQueue = queue.SimpleQueue()
        keep.append(session.declare_subscriber(base + "/ping", lambda smp, put=q.put: put(smp.payload.to_bytes())))
        threads.append(threading.Thread(target=_echo_queue_loop, args=(q, pub.put, answer, stop), daemon=True))
    elif echo_style == "fifo":
        sub = session.declare_subscriber(base + "/ping", zenoh.handlers.FifoChannel(16))
        keep.append(sub)
        threads.append(threading.Thread(target=_echo_fifo_loop, args=(sub, pub.put, answer, stop, zenoh.ZError),
                                        daemon=True))
    else:
        raise ValueError(f"unknown echo style {echo_style}")


def echo_main(spec: dict) -> int:
    import zenoh

    conf = ZenohOptions(mode="router", listen=[spec["endpoint"]], lowlatency=spec["lowlatency"]).build()
    for k, v in spec["entries"]:
        conf.insert_json5(k, v)
    session = zenoh.open(conf)
    stop = threading.Event()
    reply_of = {out: bytes(back) for _, out, back in FLEETS}  # by the length of the state received
    if spec["alloc"]:
        prov = zenoh.shm.ShmProvider.default_backend(POOL_BYTES)
        policy = zenoh.shm.GarbageCollect()

        def answer(n: int):  # the command written into a fresh SHM buffer, as the autopilot would
            r = reply_of[n]
            m = prov.alloc(len(r), policy)
            m[0:len(r)] = r
            return m
    else:
        answer = reply_of.__getitem__
    keep: list = []
    threads: list[threading.Thread] = []
    for pair in spec["pairs"]:
        _declare_echo(session, pair, answer, stop, keep, threads)
    # SHM check: which way did the payloads go (ZBytes.as_shm() on the received sample)
    flag_pub = session.declare_publisher("bench/probe/flag")
    probe_pub = session.declare_publisher("bench/probe/pong", express=True)

    def on_probe(smp):
        p = smp.payload
        flag_pub.put(b"1" if p.as_shm() is not None else b"0")
        probe_pub.put(answer(len(p.to_bytes())))
    keep.append(session.declare_subscriber("bench/probe/ping", on_probe))
    for th in threads:
        th.start()
    print("ready", flush=True)
    deadline = time.monotonic() + min(float(spec["lifetime"]), ECHO_LIFETIME_S)
    fd = sys.stdin.fileno()
    while time.monotonic() < deadline:  # until the bench closes our stdin (or dies)
        r, _, _ = select.select([fd], [], [], 0.5)
        if r and not os.read(fd, 4096):
            break
    stop.set()
    session.close()
    for th in threads:
        th.join(2.0)
    return 0


# ---------------------------------------------------------------------------------------------
# the bench side (the plant side: client)


class Watchdog:
    """Wakes a FifoChannel.recv() that waits longer than WAIT_S: it watches a batch's output list
    fill up (no cost in the measured loop) and, without progress, puts an empty session-local sample
    on the awaited key, which the loop takes as a timeout."""

    def __init__(self) -> None:
        self._cv = threading.Condition()
        self._job: tuple[list, object] | None = None
        self._closed = False
        self.fired = 0
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def arm(self, out: list, fire) -> None:
        with self._cv:
            self._job = (out, fire)
            self._cv.notify()

    def disarm(self) -> None:
        with self._cv:
            self._job = None
            self._cv.notify()

    def close(self) -> None:
        with self._cv:
            self._closed = True
            self._cv.notify()
        self._thread.join(2.0)

    def _run(self) -> None:
        job = None
        seen, last = 0, time.monotonic()
        while True:
            with self._cv:
                if self._closed:
                    return
                if self._job is not job:
                    job, seen, last = self._job, 0, time.monotonic()
                self._cv.wait(0.25)
                if self._closed:
                    return
                if job is None or self._job is not job:
                    continue
            out, fire = job
            n = len(out)
            while seen < n and out[seen]:
                seen += 1
                last = time.monotonic()
            if seen < n and time.monotonic() - last > WAIT_S:
                self.fired += 1
                last = time.monotonic()
                try:
                    fire()
                except Exception as exc:  # the session may be gone: the loop then fails on its own
                    print(f"watchdog: {exc!r}", file=sys.stderr)


def _drain_queue(q: queue.SimpleQueue) -> None:
    for _ in range(10000):
        try:
            q.get_nowait()
        except queue.Empty:
            return


def _drain_handler(h) -> None:
    for _ in range(10000):
        if h.try_recv() is None:
            return


def _poll(h, timeout: float):
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        s = h.try_recv()
        if s is not None:
            return s
        time.sleep(0.0005)
    return None


# the measured loops: one round trip is put, then wait for the answer as bytes (the plant decodes it)

def loop_queue(send, payload, get, out: list) -> None:
    pc = time.perf_counter_ns
    for i in range(len(out)):
        a = pc()
        send(payload)
        get(True, WAIT_S)  # raises queue.Empty after WAIT_S
        out[i] = pc() - a


def loop_fifo(send, payload, recv, out: list) -> None:
    pc = time.perf_counter_ns
    for i in range(len(out)):
        a = pc()
        send(payload)
        b = recv().payload.to_bytes()
        out[i] = pc() - a
        if not b:  # the watchdog's empty sample
            raise TimeoutError(f"no answer within {WAIT_S} s (FifoChannel.recv woken by the watchdog)")


def loop_query(get, payload, copy, out: list) -> None:
    pc = time.perf_counter_ns
    for i in range(len(out)):
        a = pc()
        h = get(payload=payload if copy is None else copy(payload))
        b = h.recv().ok.payload.to_bytes()  # recv raises ZError when the querier's timeout closes the channel
        out[i] = pc() - a
        if not b:
            raise TimeoutError("empty reply")


def open_client(endpoint: str, t: Transport):
    import zenoh

    last: Exception | None = None
    t_end = time.monotonic() + 10.0
    while time.monotonic() < t_end:
        conf = ZenohOptions(connect=[endpoint], lowlatency=t.lowlatency, connect_timeout_ms=2000).build()
        for k, v in t.entries():
            conf.insert_json5(k, v)
        try:
            return zenoh.open(conf)
        except zenoh.ZError as exc:
            last = exc
            time.sleep(0.1)
    raise RuntimeError(f"cannot open a client session to {endpoint}: {last}")


class Link:
    """One client session to one echo process, with the entities of each style pair."""

    def __init__(self, t: Transport, endpoint: str) -> None:
        import zenoh

        self.t = t
        self.session = open_client(endpoint, t)
        self.copy = None
        if t.shm == "alloc":
            prov = zenoh.shm.ShmProvider.default_backend(POOL_BYTES)
            policy = zenoh.shm.GarbageCollect()

            def copy(p: bytes):  # the state written into a fresh SHM buffer, as the plant would
                m = prov.alloc(len(p), policy)
                m[0:len(p)] = p
                return m
            self.copy = copy
        self.pingers: dict[str, Pinger] = {}

    def close(self) -> None:
        try:
            self.session.close()
        except Exception as exc:
            print(f"closing {self.t.name}: {exc!r}", file=sys.stderr)

    def shm_check(self) -> dict[int, tuple[bool | None, bool | None]]:
        """{out bytes: (state went through SHM, command came back through SHM)} after a few
        exchanges (Zenoh allocates its SHM pool lazily: the first large message goes without)."""
        import zenoh

        s = self.session
        pub = s.declare_publisher("bench/probe/ping", express=True)
        pong = s.declare_subscriber("bench/probe/pong", zenoh.handlers.FifoChannel(16))
        flag = s.declare_subscriber("bench/probe/flag", zenoh.handlers.FifoChannel(16))
        wait_matching(pub)
        time.sleep(0.2)
        res = {}
        for _, out, _ in FLEETS:
            payload = bytes(out)
            got: tuple[bool | None, bool | None] = (None, None)
            for _ in range(8):
                pub.put(payload if self.copy is None else self.copy(payload))
                p, f = _poll(pong, WAIT_S), _poll(flag, WAIT_S)
                got = (None if f is None else f.payload.to_bytes() == b"1",
                       None if p is None else p.payload.as_shm() is not None)
            res[out] = got
        pub.undeclare()
        pong.undeclare()
        flag.undeclare()
        return res


def wait_matching(entity, timeout: float = 10.0) -> None:
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        m = entity.matching_status
        if m if isinstance(m, bool) else m.matching:
            return
        time.sleep(0.01)
    raise TimeoutError(f"no matching echo entity within {timeout} s")


class Pinger:
    def __init__(self, link: Link, pair: str, watchdog: Watchdog) -> None:
        import zenoh

        self.link, self.pair, self.watchdog = link, pair, watchdog
        self.style = pair.split("/")[0]
        base = key_base(pair)
        s = link.session
        self.pong_key = base + "/pong"
        copy = link.copy
        if self.style == "query":
            self.querier = s.declare_querier(base + "/ping", timeout=WAIT_S,
                                             consolidation=zenoh.ConsolidationMode.NONE)
            wait_matching(self.querier)
            return
        self.pub = s.declare_publisher(base + "/ping", express=True)
        put = self.pub.put
        self.send = put if copy is None else (lambda p: put(copy(p)))
        if self.style in ("queue", "direct"):
            self.q: queue.SimpleQueue = queue.SimpleQueue()
            def cb(smp, qput=self.q.put):
                qput(smp.payload.to_bytes())
            handler = cb if self.style == "queue" else zenoh.handlers.Callback(cb, indirect=False)
            self.sub = s.declare_subscriber(self.pong_key, handler)
        elif self.style == "fifo":
            self.sub = s.declare_subscriber(self.pong_key, zenoh.handlers.FifoChannel(16))
        else:
            raise ValueError(f"unknown ping style {self.style}")
        wait_matching(self.pub)

    def handshake(self, payload: bytes) -> None:
        """Until one answer comes back (the echo's publisher may not know our subscriber yet)."""
        t_end = time.monotonic() + 10.0
        while time.monotonic() < t_end:
            if self.style == "query":
                try:
                    self.querier.get(payload=payload if self.link.copy is None else self.link.copy(payload)).recv()
                    return
                except Exception:
                    continue
            self.send(payload)
            if self.style == "fifo":
                if _poll(self.sub, 0.2) is not None:
                    self._drain()
                    return
            else:
                try:
                    self.q.get(True, 0.2)
                    self._drain()
                    return
                except queue.Empty:
                    pass
        raise TimeoutError(f"{self.link.t.name} {self.pair}: no answer to the handshake")

    def _drain(self) -> None:
        if self.style == "fifo":
            _drain_handler(self.sub)
        elif self.style in ("queue", "direct"):
            _drain_queue(self.q)

    def _fire(self) -> None:
        import zenoh

        self.link.session.put(self.pong_key, b"", allowed_destination=zenoh.Locality.SESSION_LOCAL)

    def run(self, payload: bytes, n: int) -> list[int]:
        self._drain()
        out = [0] * n
        if self.style == "query":
            loop_query(self.querier.get, payload, self.link.copy, out)
        elif self.style == "fifo":
            self.watchdog.arm(out, self._fire)
            try:
                loop_fifo(self.send, payload, self.sub.recv, out)
            finally:
                self.watchdog.disarm()
        else:
            loop_queue(self.send, payload, self.q.get, out)
        return out


@dataclass
class Config:
    t: Transport
    pair: str
    vehicles: int
    out_b: int
    back_b: int
    pinger: Pinger | None = None
    samples: list[int] = field(default_factory=list)
    round_medians: dict[int, float] = field(default_factory=dict)  # round -> median ns
    failed: str = ""

    @property
    def name(self) -> str:
        return f"{self.t.name:<16} {self.pair}"

    def median_us(self) -> float:
        return statistics.median(self.samples) / 1e3 if self.samples else math.nan

    def p99_us(self) -> float:
        if not self.samples:
            return math.nan
        s = sorted(self.samples)
        return s[min(len(s) - 1, int(0.99 * len(s)))] / 1e3


# ---------------------------------------------------------------------------------------------
# processes


def start_echo(t: Transport, endpoint: str) -> subprocess.Popen:
    spec = {"endpoint": endpoint, "lowlatency": t.lowlatency, "entries": t.entries(), "alloc": t.shm == "alloc",
            "pairs": pairs_for(t), "lifetime": ECHO_LIFETIME_S}
    return subprocess.Popen([sys.executable, str(Path(__file__).resolve()), "--echo", json.dumps(spec)],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, cwd=str(ROOT), start_new_session=True)


def wait_ready(p: subprocess.Popen, name: str, timeout: float = 60.0) -> None:
    fd = p.stdout.fileno()
    buf = b""
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        if p.poll() is not None:
            raise RuntimeError(f"echo {name} exited with {p.returncode} before it was ready")
        r, _, _ = select.select([fd], [], [], 0.2)
        if r:
            chunk = os.read(fd, 4096)
            if not chunk:
                raise RuntimeError(f"echo {name} closed its stdout before it was ready")
            buf += chunk
            if b"ready" in buf:
                return
    raise TimeoutError(f"echo {name} not ready within {timeout} s")


def stop_echo(p: subprocess.Popen) -> None:
    try:
        if p.stdin:
            p.stdin.close()  # the echo's signal to close its session and exit
    except OSError:
        pass
    try:
        p.wait(5.0)
        return
    except subprocess.TimeoutExpired:
        pass
    for sig in (signal.SIGTERM, signal.SIGKILL):
        try:
            os.killpg(p.pid, sig)
        except ProcessLookupError:
            return
        try:
            p.wait(5.0)
            return
        except subprocess.TimeoutExpired:
            continue


# ---------------------------------------------------------------------------------------------
# in-process costs


def micro() -> list[tuple[str, tuple[float, float], str]]:
    """(operation, (best, median) ns per call of 7 timed batches, note)."""
    import numpy as np
    import zenoh

    pc = time.perf_counter_ns

    def cost(fn, k: int = 2000) -> tuple[float, float]:
        r = []
        for _ in range(7):
            a = pc()
            for _ in range(k):
                fn()
            r.append((pc() - a) / k)
        return min(r), statistics.median(r)

    na = (math.nan, math.nan)
    rows: list[tuple[str, tuple[float, float], str]] = []
    rows.append(("empty Python call (the loop's own overhead, in every row)", cost(lambda: None), ""))
    rows.append(("time.perf_counter()", cost(time.perf_counter), ""))
    rows.append(("time.perf_counter_ns()", cost(time.perf_counter_ns), ""))
    y, u, w = np.zeros(34), np.zeros(9), np.zeros(3)
    enc = msg.FastEncoder(msg.Kind.STATE)
    rows.append(("FastEncoder(STATE).pack(seq, t_ns, y, u, wind)", cost(lambda: enc.pack(1, 2, y, u, w)), "1 vehicle"))
    aenc = msg.FastEncoder(msg.Kind.ACTUATOR)
    rows.append(("FastEncoder(ACTUATOR).pack(seq, t_ns, u)", cost(lambda: aenc.pack(1, 2, u)), "1 vehicle"))
    state = enc.pack(1, 2, y, u, w)
    K = msg.Kind.STATE

    def dec1():
        msg.decode_header(state, K)
        msg.floats(state, K)
    rows.append(("decode_header + floats (STATE, bytes)", cost(dec1), "1 vehicle"))
    for n, out_b, _ in FLEETS[1:]:
        encs = [msg.FastEncoder(msg.Kind.STATE, vehicle=i) for i in range(n)]
        rows.append((f"{n} x FastEncoder.pack + b''.join", cost(lambda encs=encs: b"".join(
            [e.pack(1, 2, y, u, w) for e in encs]), 300), f"{out_b} B fleet message"))
        fleet = b"".join(e.pack(1, 2, y, u, w) for e in encs)
        mv = memoryview(fleet)
        offs = [i * STATE_B for i in range(n)]

        def dec_mv(mv=mv, offs=offs):
            for o in offs:
                v = mv[o:o + STATE_B]
                msg.decode_header(v, K)
                msg.floats(v, K)

        def dec_bytes(fleet=fleet, offs=offs):
            for o in offs:
                v = fleet[o:o + STATE_B]
                msg.decode_header(v, K)
                msg.floats(v, K)
        rows.append((f"{n} x decode_header + floats on memoryview slices", cost(dec_mv, 300), "zero-copy slices"))
        rows.append((f"{n} x decode_header + floats on bytes slices", cost(dec_bytes, 300), "copying slices"))
    for _, out_b, _ in FLEETS:
        b = bytes(out_b)
        zb = zenoh.ZBytes(b)
        ba = bytearray(b)
        rows.append((f"zenoh.ZBytes(bytes) {out_b} B", cost(lambda b=b: zenoh.ZBytes(b)), "what put() converts"))
        rows.append((f"ZBytes.to_bytes() {out_b} B", cost(zb.to_bytes), "copy out of Zenoh"))
        rows.append((f"bytes(ZBytes) {out_b} B", cost(lambda zb=zb: bytes(zb)), "copy out of Zenoh"))
        rows.append((f"bytes(bytearray) {out_b} B", cost(lambda ba=ba: bytes(ba)), "plain copy"))
        rows.append((f"memoryview(bytes)[0:{out_b}]", cost(lambda b=b, n=out_b: memoryview(b)[0:n]), "zero-copy view"))
    try:
        memoryview(zenoh.ZBytes(b"x"))
        rows.append(("memoryview(ZBytes)", na, "works"))
    except TypeError as exc:
        rows.append(("memoryview(ZBytes)", na, f"unsupported: TypeError: {exc}"))
    prov = zenoh.shm.ShmProvider.default_backend(POOL_BYTES)
    policy = zenoh.shm.GarbageCollect()
    for _, out_b, _ in (FLEETS[0], FLEETS[2]):
        b = bytes(out_b)

        def shm_fill(b=b, n=out_b):
            m = prov.alloc(n, policy)
            m[0:n] = b
        rows.append((f"ShmProvider.alloc + fill {out_b} B", cost(shm_fill, 500), "explicit SHM per message"))
        m = prov.alloc(out_b, policy)
        m[0:out_b] = b
        zs = zenoh.ZBytes(m)
        rows.append((f"ZBytes(ShmMut).to_bytes() {out_b} B", cost(zs.to_bytes), "copy out of SHM"))
    try:
        memoryview(zs.as_shm())
        rows.append(("memoryview(ZShm)", na, "works"))
    except TypeError as exc:
        rows.append(("memoryview(ZShm)", na, f"unsupported: TypeError: {exc}"))
    return rows


# ---------------------------------------------------------------------------------------------
# report


def geomean(xs: list[float]) -> float:
    xs = [x for x in xs if x > 0 and math.isfinite(x)]
    return math.exp(sum(math.log(x) for x in xs) / len(xs)) if xs else math.nan


def print_table(configs: list[Config]) -> None:
    ok = [c for c in configs if c.samples]
    fastest_all = min((c.median_us() for c in ok), default=math.nan)
    print("\nRound trip (this process puts the state, waits for the command as bytes), by payload.")
    print("x fastest: median / the fastest median of the same payload; x today: median / tcp-ll queue/queue of"
          " the same payload;\nrounds: the lowest and highest per-round median; RTF limit: 1 ms / median (before any"
          " computation).")
    for n, out_b, back_b in FLEETS:
        group = [c for c in configs if c.vehicles == n]
        good = sorted((c for c in group if c.samples), key=lambda c: c.median_us())
        if not good:
            continue
        best = good[0].median_us()
        today = next((c.median_us() for c in good if c.t.name == BASE and c.pair == TODAY), math.nan)
        print(f"\n{n} vehicle(s): {out_b} B out / {back_b} B back")
        print(f"  {'configuration':<34} {'median us':>9} {'p99 us':>8} {'x fastest':>9} {'x today':>8} "
              f"{'rounds (median us)':>19} {'RTF limit':>9}")
        for c in good:
            m = c.median_us()
            rm = list(c.round_medians.values())
            print(f"  {c.name:<34} {m:9.1f} {c.p99_us():8.1f} {m / best:9.2f} {m / today:8.2f} "
                  f"{min(rm) / 1e3:9.1f}-{max(rm) / 1e3:<9.1f} {1e3 / m:8.1f}x")
        for c in group:
            if c.failed:
                print(f"  {c.name:<34} FAILED: {c.failed}")
    print(f"\nfastest median overall: {fastest_all:.1f} us")


@dataclass
class Paired:
    """A / B from the per-round medians of the same rounds (the interleaving makes them comparable):
    the geometric mean over rounds (and payloads), and the lowest and highest per-round value."""

    ratio: float
    lo: float
    hi: float

    def __str__(self) -> str:
        return f"{self.ratio:.2f}x [{self.lo:.2f}-{self.hi:.2f}]" if math.isfinite(self.ratio) else "n/a"

    @property
    def faster(self) -> bool:  # A faster than B in every round
        return self.hi < 1.0

    @property
    def slower(self) -> bool:
        return self.lo > 1.0


def paired(by_key: dict, a: tuple[str, str], b: tuple[str, str], sizes: list[int]) -> Paired:
    per_round: dict[int, list[float]] = {}
    for n in sizes:
        ca, cb = by_key.get((*a, n)), by_key.get((*b, n))
        if ca is None or cb is None:
            return Paired(math.nan, math.nan, math.nan)
        for r in ca.round_medians.keys() & cb.round_medians.keys():
            per_round.setdefault(r, []).append(ca.round_medians[r] / cb.round_medians[r])
    rounds = [geomean(v) for v in per_round.values() if len(v) == len(sizes)]
    if not rounds:
        return Paired(math.nan, math.nan, math.nan)
    return Paired(geomean(rounds), min(rounds), max(rounds))


def recommend(configs: list[Config], costs: dict[str, float]) -> str:
    by_key = {(c.t.name, c.pair, c.vehicles): c for c in configs if c.samples}
    sizes = [n for n, _, _ in FLEETS]
    big = sizes[-1]

    def rel(a_t: str, a_pair: str, b_t: str = BASE, b_pair: str = TODAY, only: list[int] | None = None) -> Paired:
        return paired(by_key, (a_t, a_pair), (b_t, b_pair), only or sizes)

    def us(t: str, pair: str, n: int = 1) -> str:
        c = by_key.get((t, pair, n))
        return f"{c.median_us():.0f}" if c else "n/a"

    pairs = [p for p in STYLE_PAIRS if all((BASE, p, n) in by_key for n in sizes)]
    if TODAY not in pairs:
        return "Recommendation: not enough successful configurations to recommend anything (see the failures above)."
    score = {p: rel(BASE, p) for p in pairs}
    loop_pairs = [p for p in pairs if p.split("/")[1] in LOOP_ECHO]
    best = min(pairs, key=lambda p: score[p].ratio)
    best_loop = min(loop_pairs, key=lambda p: score[p].ratio)

    def listing(ps: list[str]) -> str:
        ps = [p for p in ps if p in score]
        return ", ".join(f"{p} {score[p]} ({us(BASE, p)} us)" for p in sorted(ps, key=lambda p: score[p].ratio))

    parts = [
        "Recommendation. Ratios are to today's tcp-ll queue/queue unless said otherwise, from the per-round medians "
        "(geometric mean over rounds and 1/10/30 vehicles, [lowest-highest round]); a difference counts only "
        "when every round agrees; 1-vehicle medians in us in brackets."]
    noise = [rel("tcp-ll-shmoff", p, BASE, p, [1]) for p in TRANSPORT_PAIRS]
    noise = [x for x in noise if math.isfinite(x.ratio)]
    if noise:
        parts.append("Noise check: at 1 vehicle tcp-ll-shmoff and tcp-ll run the same path (neither uses SHM for "
                     f"400/104 B) and compare at {', '.join(str(x) for x in noise)}.")
    parts += [
        f"Receive style: fastest {best} {score[best]}; fastest with the autopilot computing on its loop thread "
        f"{best_loop} {score[best_loop]}.",
        f"Plant side (echo on fifo): {listing(['queue/fifo', 'fifo/fifo', 'direct/fifo'])}.",
        f"Autopilot side (plant on fifo): {listing(['fifo/queue', 'fifo/fifo', 'fifo/cb', 'fifo/cbdirect'])}; "
        f"query/queryable {score.get('query/queryable', 'n/a')}; lockstep_rtf.py's bare queue/cb "
        f"{score.get('queue/cb', 'n/a')}.",
    ]
    if best != best_loop:
        cb_vs = rel(BASE, best, BASE, best_loop)
        parts.append(
            f"Answering in the callback ({best}) is {cb_vs} of {best_loop}"
            + (", " if cb_vs.faster else " (not consistent across rounds), ")
            + "but the command then runs on a Zenoh thread and the autopilot's other inputs wait behind the "
            "controller step; keep the computation on the loop thread unless that gain is needed.")
    tp = "fifo/fifo"
    tnames = [t.name for t in TRANSPORTS if t.name != BASE and all((t.name, tp, n) in by_key for n in sizes)]
    tscore = {t: rel(t, tp, BASE, tp) for t in tnames}
    qscore = {t.name: rel(t.name, TODAY, BASE, TODAY) for t in TRANSPORTS
              if t.name != BASE and all((t.name, TODAY, n) in by_key for n in sizes)}
    best_t = BASE
    if tnames:
        ft = ", ".join(f"{t} {tscore[t]}" for t in sorted(tnames, key=lambda t: tscore[t].ratio))
        qt = ", ".join(f"{t} {qscore[t]}" for t in sorted(qscore, key=lambda t: qscore[t].ratio))
        parts.append(f"Transports against tcp-ll with the same pair: {ft} ({tp}); {qt} ({TODAY}).")
        if "tcp-qos" in tscore:
            parts.append(f"Keep transport/unicast/lowlatency=true (off: {tscore['tcp-qos']}).")
        if "unix-ll" in tscore:
            u, uq = tscore["unix-ll"], qscore.get("unix-ll")
            clear = u.faster and (uq is None or uq.faster)
            if clear:
                best_t = "unix-ll"
            parts.append(f"unixsock-stream/<path> {'is consistently faster' if clear else 'shows no consistent gain'}"
                         + (": worth using for one-host runs, TCP staying for containers and other hosts."
                            if clear else ", so TCP loopback can stay."))
    shm_off = False
    if "tcp-ll-shmoff" in tscore:
        off_big = rel("tcp-ll-shmoff", tp, BASE, tp, [big])
        off_big_q = rel("tcp-ll-shmoff", TODAY, BASE, TODAY, [big])
        shm_off = off_big.faster and off_big_q.faster
        parts.append(
            "Shared memory is on by default in this build and takes every message >= 3072 B (here the 10/30-vehicle "
            f"states and the 30-vehicle commands). With transport/shared_memory/enabled=false the {big}-vehicle "
            f"exchange is {off_big} ({us('tcp-ll-shmoff', tp, big)} vs {us(BASE, tp, big)} us, {tp}) and "
            f"{off_big_q} ({TODAY}); SHM for every message (threshold 64 B) is "
            f"{tscore.get('tcp-ll-shmall', 'n/a')}, explicit ShmProvider buffers {tscore.get('tcp-ll-shmalloc', 'n/a')}"
            + (": at these sizes a copy is cheaper than SHM, so turn it off." if shm_off
               else ": no consistent gain either way, leave it at its default."))
    cfg = "transport/unicast/lowlatency=true, qos off (today's ZenohOptions)"
    cfg += ", transport/shared_memory/enabled=false" if shm_off else ", shared memory at its default"
    c1 = by_key.get((best_t, best_loop, 1)) or by_key.get((BASE, best_loop, 1))
    # the suggestion: the uniform change (fifo on both sides) unless another loop-thread pair beats it in every round
    pick = best_loop
    if "fifo/fifo" in score and pick != "fifo/fifo" and not rel(BASE, pick, BASE, "fifo/fifo").faster:
        pick = "fifo/fifo"
    ping, echo = pick.split("/")
    c1 = by_key.get((best_t, pick, 1)) or by_key[(BASE, pick, 1)]
    today1 = by_key[(BASE, TODAY, 1)].median_us()
    parts.append(f"Suggested: {pick} (plant: {DESCRIBE[ping]}; autopilot: {DESCRIBE[echo]}"
                 + ("" if pick == best_loop else f"; {best_loop} was within the noise of it")
                 + f") on {best_t}, {cfg}: {c1.median_us():.0f} us for 1 vehicle against {today1:.0f} us today "
                 f"({score[pick]} over all sizes), a lockstep limit of {1e3 / c1.median_us():.1f}x real time "
                 "before any computation.")
    bare = score.get("queue/cb")
    dec, enc = costs.get("decode_header + floats (STATE, bytes)"), costs.get(
        "FastEncoder(STATE).pack(seq, t_ns, y, u, wind)")
    if bare is not None and dec is not None and enc is not None:
        parts.append(
            f"The receive style is worth about {today1 - c1.median_us():.0f} us per period; today's queue/queue is "
            f"only {1 / bare.ratio:.2f}x lockstep_rtf.py's bare queue/cb, so the lockstep's 0.27 of the bare limit "
            f"comes mostly from the work done each period, not from Zenoh: here decode_header + floats alone costs "
            f"{dec / 1e3:.1f} us per vehicle and FastEncoder.pack {enc / 1e3:.1f} us (best of 7; x30 for a fleet "
            f"message, against a {c1.median_us():.0f} us round trip).")
    return " ".join(parts)


# ---------------------------------------------------------------------------------------------


def _link_and_configs(t: Transport, sockdir: str, links: dict[str, Link], watchdog: Watchdog) -> list[Config]:
    """Transport t's link (into links; none if it cannot be opened, said) and its configurations, each
    with its pinger or why it has none."""
    try:
        links[t.name] = Link(t, t.endpoint(sockdir))
    except Exception as exc:
        print(f"transport {t.name}: {exc!r}")
        return []
    configs: list[Config] = []
    for pair in pairs_for(t):
        cs = [Config(t, pair, n, o, b) for n, o, b in FLEETS]
        configs += cs
        try:
            p = Pinger(links[t.name], pair, watchdog)
            p.handshake(bytes(FLEETS[0][1]))
            for c in cs:
                c.pinger = p
        except Exception as exc:
            for c in cs:
                c.failed = f"set-up: {exc!r}"
    return configs


def _run_round(order: list[Config], r: int, warmup: int, count: int) -> None:
    """Round r: each configuration in order (those that have not failed) warms up, then records count
    round trips; one that fails says so and is left out from then on."""
    for c in order:
        if c.failed or c.pinger is None:
            continue
        payload = bytes(c.out_b)
        try:
            gc.collect()
            c.pinger.run(payload, warmup)
            s = c.pinger.run(payload, count)
        except Exception as exc:
            c.failed = f"round {r + 1}: {exc!r}"
            continue
        c.samples += s
        c.round_medians[r] = statistics.median(s)


def _print_shm_check(links: dict[str, Link]) -> None:
    print("\nSHM actually used (ZBytes.as_shm() of the received payload, after a few exchanges): "
          "state -> echo / command -> back")
    for name, link in links.items():
        try:
            chk = link.shm_check()
            print(f"  {name:<16} " + ", ".join(f"{o} B: {'yes' if a else 'no'}/{'yes' if b else 'no'}"
                                              for o, (a, b) in chk.items()))
        except Exception as exc:
            print(f"  {name:<16} check failed: {exc!r}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rounds", type=int, default=5, help="interleaved rounds (default 5)")
    ap.add_argument("--count", type=int, default=2000, help="round trips per configuration per round (default 2000)")
    ap.add_argument("--warmup", type=int, default=100, help="unrecorded round trips before each batch (default 100)")
    ap.add_argument("--seed", type=int, default=1, help="seed of the per-round shuffle")
    ap.add_argument("--echo", metavar="SPEC", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.echo:
        return echo_main(json.loads(args.echo))

    import zenoh

    def on_term(signum, _frame):
        raise SystemExit(128 + signum)
    signal.signal(signal.SIGTERM, on_term)
    from importlib.metadata import version

    print(f"eclipse-zenoh {version('eclipse-zenoh')}, Python {sys.version.split()[0]}, "
          f"CPUs allowed: {sorted(os.sched_getaffinity(0))}, load average {os.getloadavg()[0]:.2f}")
    print(f"shared memory: zenoh.shm present ({', '.join(n for n in zenoh.shm.__all__)}); default "
          f"transport/shared_memory = {zenoh.Config().get_json('transport/shared_memory')}")
    sockdir = tempfile.mkdtemp(prefix="zx-")
    echos: dict[str, subprocess.Popen] = {}
    links: dict[str, Link] = {}
    watchdog = Watchdog()
    configs: list[Config] = []
    t_start = time.monotonic()
    try:
        for t in TRANSPORTS:
            echos[t.name] = start_echo(t, t.endpoint(sockdir))
        for t in TRANSPORTS:
            wait_ready(echos[t.name], t.name)
        for t in TRANSPORTS:
            configs += _link_and_configs(t, sockdir, links, watchdog)
        print(f"{len(TRANSPORTS)} echo processes, {len(configs)} configurations, {args.rounds} rounds x "
              f"{args.count} round trips (+{args.warmup} warm-up) each; set-up {time.monotonic() - t_start:.1f} s")
        rng = random.Random(args.seed)
        order = list(configs)
        for r in range(args.rounds):
            rng.shuffle(order)
            t_round = time.monotonic()
            _run_round(order, r, args.warmup, args.count)
            print(f"round {r + 1}/{args.rounds}: {time.monotonic() - t_round:.1f} s", flush=True)
        _print_shm_check(links)
        if watchdog.fired:
            print(f"watchdog fired {watchdog.fired} time(s)")
    finally:
        watchdog.close()
        for link in links.values():
            link.close()
        for p in echos.values():
            stop_echo(p)
        shutil.rmtree(sockdir, ignore_errors=True)
    print_table(configs)
    print("\nIn-process Python costs, ns per call (best and median of 7 batches; each includes the empty-call "
          "overhead):")
    print(f"  {'operation':<52} {'best':>8} {'median':>8}")
    rows = micro()
    for name, (lo, mid), note in rows:
        figs = f"{'':>8} {'':>8}" if math.isnan(lo) else f"{lo:8.0f} {mid:8.0f}"
        print(f"  {name:<52} {figs}  {note}")
    print()
    print(recommend(configs, {name: lo for name, (lo, _), _ in rows}))
    print(f"\ntotal {time.monotonic() - t_start:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
