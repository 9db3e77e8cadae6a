"""`python -m sitl.view.process`: the live 3D view of a fleet, a Foxglove WebSocket server.

It subscribes over Zenoh, as the flight logger does, to each vehicle's truth, estimate, status,
VIEW, lists and parameters (sitl/view/fleet.py) and serves, on ws://HOST:PORT (default
127.0.0.1:8765, subprotocol ``foxglove.sdk.v1``): ``/tf`` (the truth's frame trees, one message for
all vehicles), ``/tf_est`` (the estimate's), ``/scene`` (one SceneUpdate for all vehicles) and
``/vehicle_N/plot`` (JSON). Rates are wall clock and bounded whatever the speed and the fleet: the
scene and the frame trees at 30 Hz (the viewer keeps an entity until the next of its id, so the
scene's trails, fences and waypoints go at 10 Hz, and what is constant in its frame, the vehicles'
bodies, at 1 Hz and to each new subscriber at once: at 30 Hz only the thrust arrows), the plots at
50 Hz for up to three vehicles (larger fleets take turns: at most 150 plot messages a second). On a
busy machine fewer: with no idle core the periods stretch to keep the view within ``--cpu-budget``
of a core (sitl/view/budget.py). Each frame is made of the latest data (what came in between is
dropped, so a slow or absent viewer never slows the simulation, which does not wait for this process
at all). Message times are simulated time, and the server, which advertises the Time capability,
broadcasts the newest simulated time, so panels and trails follow at any --speed. It runs under
SCHED_IDLE (tricopter_common/runtime.py background_priority: a simulation thread that wakes preempts it
at once). The SDK (the ``[view]``
extra) is imported here only."""

from __future__ import annotations

import argparse
import json
import math
import sys
import threading
import time
from typing import Any

from sitl.view import plot as vplot
from sitl.view import scene
from sitl.view.budget import DEFAULT_CPU_CORES, WINDOW_S, FrameBudget, read_idle_s
from sitl.view.fleet import SUBSCRIBED, FleetView, round_robin
from tricopter_common.runtime import StopFlag, add_fleet_args, background_priority, fleet_ids, fleet_name, setup_logging
from tricopter_common.transport import add_zenoh_args, open_session, options_from_args

DEFAULT_PORT = 8765
SCENE_EVERY_S = 1 / 30  # the scene and the frame trees, in one frame (their kinematics computed once)
PLOT_EVERY_S = 1 / 50  # the plots and the server's time
# the scene's slow entities (trails, fences, waypoints: most of its bytes) in one scene frame of this
# many (10 Hz); the viewer keeps them in between. 14.7 kB -> 6.7 kB a vehicle in the other frames.
SLOW_EVERY = 3
# the entities constant in their frames (the bases, VAs, rings, ghosts: 5.9 kB of a vehicle's 6.2) in one
# scene frame of this many (1 Hz), and in the first after any viewer subscribes to the scene
STATIC_EVERY = 30
NOTE_EVERY_S = 30.0  # the log's note that the budget stretched or relaxed the frame periods, at most this often
ASKS, ASK_EVERY_S = 5, 2.0  # the parameters and lists asked of each vehicle at most this often
PLOTS_PER_FRAME = 3  # vehicles' plots per 50 Hz frame: at most 150 plot messages/s whatever the fleet
RING = 1  # the samples each high-rate subscriber keeps between frames: the newest (a frame shows the latest)
KEEP_ALL = ("lists", "param")  # every sample of these counts (a list comes item by item)
FIFO_MAX = 4096  # their samples waiting between frames, per vehicle (a mission's items, a parameter list)


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="tricopter-view", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    add_fleet_args(p, "shown")
    p.add_argument("--view-port", type=int, default=DEFAULT_PORT, help=f"the WebSocket port (default {DEFAULT_PORT})")
    p.add_argument("--view-host", default="127.0.0.1", help="the address it listens on (default 127.0.0.1)")
    p.add_argument("--cpu-budget", type=float, default=DEFAULT_CPU_CORES, metavar="CORES",
                   help="the view's CPU on a busy machine, in cores: its frame periods stretch to stay within "
                        f"it when no core is idle (sitl/view/budget.py; default {DEFAULT_CPU_CORES})")
    p.add_argument("--log-level", default="INFO")
    add_zenoh_args(p)
    args = p.parse_args(argv)
    if not 0 < args.view_port < 65536:
        p.error(f"--view-port {args.view_port}: not a port")
    if not (args.cpu_budget > 0.0 and math.isfinite(args.cpu_budget)):
        p.error(f"--cpu-budget {args.cpu_budget}: a positive number of cores")
    args.ids = fleet_ids(p, args)
    return args


class Frames:
    """The view's loop, a turn at a time: ask the vehicles for their lists (until they answer), wait
    for the next frame, drain the subscribers, and send the plots' and the scene's frames when due, at
    periods the CPU budget stretches. The server, the channels, the subscribers and the publisher of
    the asks are given (main wires them); the clock is time.monotonic."""

    def __init__(self, view: Any, server: Any, ch: dict[str, Any], plot_ch: dict[int, Any], subs: list[Any],
                 send_command: Any, subscribed: threading.Event, budget: FrameBudget, log: Any) -> None:
        self.view, self.server, self.ch, self.plot_ch, self.send, self.subscribed = (
            view, server, ch, plot_ch, send_command, subscribed)
        self.budget, self.log = budget, log
        self.ids = list(plot_ch)
        self.high_rate = [(v, n, sub) for v, n, sub in subs if n not in KEEP_ALL]
        self.keep_all = [(v, n, sub) for v, n, sub in subs if n in KEEP_ALL]
        self.asked = dict.fromkeys(self.ids, 0)
        self.frame = 0  # 50 Hz frames sent (the plots' round robin)
        self.scene_frame = 0  # 30 Hz scene frames (the slow and static entities' turns)
        self.next_ask = self.next_plot = self.next_scene = self.next_budget = time.monotonic()
        self.stretch, self.throttled, self.next_note = 1.0, False, 0.0

    def turn(self, wait: Any) -> None:
        """One turn; ``wait(seconds)`` sleeps until the next frame (or the stop)."""
        now = time.monotonic()
        if now >= self.next_ask:
            self.ask(now)
        wait(max(0.0, min(self.next_plot, self.next_scene) - time.monotonic()))
        # nothing is built for a channel no viewer subscribes to (has_sinks), and with no viewer at
        # all the high-rate samples are not even decoded (their rings keep the newest)
        watched = any(c.has_sinks() for c in (*self.ch.values(), *self.plot_ch.values()))
        self.drain(watched)
        now = time.monotonic()
        if now >= self.next_budget:
            self.budget_turn(now)
        if now >= self.next_plot:
            self.next_plot = now + PLOT_EVERY_S * self.stretch
            t = self.view.latest_t_s()
            if watched and t == t:  # not NaN: something to show
                self.server.broadcast_time(scene.sim_ns(t))
            self.plots()
        if now >= self.next_scene:
            self.next_scene = now + SCENE_EVERY_S * self.stretch
            self.scene()

    def ask(self, now: float) -> None:
        """The parameters (the fence's) and the lists of each vehicle not heard yet (at most ASKS times)."""
        from tricopter_common import messages as msg

        self.next_ask = now + ASK_EVERY_S
        for v, d in self.view.v.items():
            if self.asked[v] < ASKS and not (d.params_heard and d.lists_heard):
                self.asked[v] += 1
                for command in (msg.Command.PARAM_LIST, msg.Command.LIST_GET):
                    rec = {"request_id": 0x7FE00000 + 2 * v + (command == msg.Command.LIST_GET),
                           "command": int(command)}
                    self.send(v, msg.encode(msg.Kind.COMMAND, rec, seq=0, t_ns=0, vehicle=v))

    def drain(self, watched: bool) -> None:
        for vid, name, sub in self.keep_all + (self.high_rate if watched else []):  # bounded by the channels
            for _ in range(FIFO_MAX):
                sample = sub.try_recv()
                if sample is None:
                    break
                self.view.on(vid, name, sample.payload.to_bytes())

    def budget_turn(self, now: float) -> None:
        """The frame periods, stretched on a busy machine (sitl/view/budget.py), with a note in the log
        at most every NOTE_EVERY_S when they stretch or relax."""
        b = self.budget
        self.next_budget = now + WINDOW_S
        self.stretch = b.update(now, time.process_time(), read_idle_s())
        if (self.stretch > 1.0) != self.throttled and now >= self.next_note:
            self.throttled, self.next_note = self.stretch > 1.0, now + NOTE_EVERY_S
            self.log.info("the view at %s (its CPU %.2f cores, the machine's idle %s)",
                          f"1/{self.stretch:.1f} of its frame rates: no idle core" if self.throttled
                          else "its frame rates", b.last_cpu_cores,
                          "unknown" if b.last_idle_cores is None else f"{b.last_idle_cores:.2f} cores")

    def plots(self) -> None:
        self.frame += 1
        plotted = [v for v in round_robin(self.ids, self.frame, PLOTS_PER_FRAME) if self.plot_ch[v].has_sinks()]
        for vid, t_s, values in self.view.plots(plotted) if plotted else ():
            self.plot_ch[vid].log(json.dumps(values, allow_nan=False).encode(), log_time=scene.sim_ns(t_s))

    def scene(self) -> None:
        for name, est in (("tf", False), ("tf_est", True)):
            tf = self.view.tf_all(est=est) if self.ch[name].has_sinks() else None
            if tf is not None:  # one message for the whole fleet: the rate does not grow with it
                self.ch[name].log(tf[1], log_time=scene.sim_ns(tf[0]))
        scene_ch = self.ch["scene"]
        if self.subscribed.is_set() or not scene_ch.has_sinks():
            self.subscribed.clear()
            self.scene_frame = 0  # the next scene has every entity
        if not scene_ch.has_sinks():
            return
        sc = self.view.scene(slow=self.scene_frame % SLOW_EVERY == 0, static=self.scene_frame % STATIC_EVERY == 0)
        if sc is not None:
            scene_ch.log(sc[1], log_time=scene.sim_ns(sc[0]))
            self.scene_frame += 1


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    why_not = background_priority()  # before any thread starts: the simulation's loops come first
    ids = args.ids
    log = setup_logging(fleet_name("view", ids), args.log_level)
    if why_not:
        log.warning("%s: the simulation's threads may wait for the view's", why_not)
    try:
        import foxglove
        from foxglove.channels import FrameTransformsChannel, SceneUpdateChannel
    except ImportError:
        log.error("the live view needs the [view] extra: pip install 'tricopter-sitl[view]' (foxglove-sdk)")
        return 2
    from tricopter_common.params import sitl_vehicle

    stop = StopFlag()
    ctx = foxglove.Context()
    subscribed = threading.Event()  # a viewer subscribed to the scene: its next one has every entity

    # foxglove.websocket's, imported (not re-exported in __all__) by foxglove
    class Listener(foxglove.ServerListener):  # pyright: ignore[reportPrivateImportUsage]
        def on_subscribe(self, _client: Any, channel: Any) -> None:  # on the SDK's thread: a flag only
            if channel.topic == scene.TOPIC_SCENE:
                subscribed.set()

    try:
        server = foxglove.start_server(name="tricopter-sitl", host=args.view_host, port=args.view_port,
                                       capabilities=[foxglove.Capability.Time], server_listener=Listener(),
                                       context=ctx)
    except Exception as exc:  # the SDK's error for a port in use or an address it cannot bind
        log.error("the view cannot listen on %s:%d: %s", args.view_host, args.view_port, exc)
        return 2
    tf_ch = FrameTransformsChannel("/tf", context=ctx)
    tf_est_ch = FrameTransformsChannel("/tf_est", context=ctx)
    scene_ch = SceneUpdateChannel("/scene", context=ctx)
    plot_ch = {v: foxglove.Channel(vplot.plot_topic(v), schema=vplot.PLOT_SCHEMA, context=ctx) for v in ids}
    session = open_session(options_from_args(args, ids[0], "view"), log, stop=lambda: bool(stop))
    if session is None:
        server.stop()
        return 0
    import zenoh

    view = FleetView(ids, scene.VehicleGeometry.from_params(sitl_vehicle()))
    # No Python callback (zenoh-python runs each in a thread of its own: 60 threads for 10 vehicles,
    # waking for every sample): each subscriber keeps its newest samples in Zenoh's own ring (what
    # came in between a frame's drain is dropped there), the lists and parameters every sample in a
    # FIFO; the loop below drains them at each frame.
    subs = [(v, t.name, session.declare_subscriber(
        t.key(v), zenoh.handlers.FifoChannel(FIFO_MAX) if t.name in KEEP_ALL else zenoh.handlers.RingChannel(RING)))
        for v in ids for t in SUBSCRIBED]
    log.info("live view of %d vehicle(s) on ws://%s:%d (Foxglove: Open connection, Foxglove WebSocket)",
             len(ids), args.view_host, server.port)
    from tricopter_common import topics

    cmd = {v: session.declare_publisher(topics.COMMAND.key(v)) for v in ids}
    loop = Frames(view, server, {"tf": tf_ch, "tf_est": tf_est_ch, "scene": scene_ch}, plot_ch, subs,
                  lambda v, b: cmd[v].put(b), subscribed, FrameBudget(cpu_cores=args.cpu_budget), log)
    try:
        while not stop:
            loop.turn(stop.event.wait)
    finally:
        for _, _, sub in subs:
            sub.undeclare()
        session.close()
        server.stop()
        log.info("stopped; %d messages refused", view.drops)
    return 0


if __name__ == "__main__":
    sys.exit(main())
