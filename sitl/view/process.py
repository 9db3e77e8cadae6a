"""`python -m sitl.view.process`: the live 3D view of a fleet, a Foxglove WebSocket server.

It subscribes over Zenoh, as the flight logger does, to each vehicle's truth, estimate, status,
VIEW, lists and parameters (sitl/view/fleet.py) and serves, on ws://HOST:PORT (default
127.0.0.1:8765, subprotocol ``foxglove.sdk.v1``): ``/tf`` (the truth's frame trees, one message for
all vehicles), ``/tf_est`` (the estimate's), ``/scene`` (one SceneUpdate for all vehicles) and
``/vehicle_N/plot`` (JSON). Rates are wall clock and bounded whatever the speed and the fleet: the
scene at 30 Hz (its trails, fences and waypoints at 10 Hz: the viewer keeps an entity until the next
of its id), the frame trees at 50 Hz, the plots at 50 Hz for up to three vehicles (larger fleets
take turns: at most 150 plot messages a second), each from the latest data (what came in between is dropped, so
a slow or absent viewer never slows the simulation, which does not wait for this process at all).
Message times are simulated time, and the server, which advertises the Time capability, broadcasts
the newest simulated time, so panels and trails follow at any --speed. The SDK (the ``[view]``
extra) is imported here only."""

from __future__ import annotations

import argparse
import json
import queue
import sys
import time

from tricopter_common.runtime import StopFlag, add_fleet_args, fleet_ids, fleet_name, setup_logging
from tricopter_common.transport import add_zenoh_args, open_session, options_from_args

DEFAULT_PORT = 8765
SCENE_EVERY_S = 1 / 30
# the scene's slow entities (trails, fences, waypoints: most of its bytes) in one scene frame of this
# many (10 Hz); the viewer keeps them in between. 14.7 kB -> 6.7 kB a vehicle in the other frames.
SLOW_EVERY = 3
TF_EVERY_S = 1 / 50
ASKS, ASK_EVERY_S = 5, 2.0  # the parameters and lists asked of each vehicle at most this often
PLOTS_PER_FRAME = 3  # vehicles' plots per 50 Hz frame: at most 150 plot messages/s whatever the fleet
QUEUE_MAX = 5000  # messages waiting (a few seconds of a fleet's); past it they are dropped, counted


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="tricopter-view", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    add_fleet_args(p, "shown")
    p.add_argument("--view-port", type=int, default=DEFAULT_PORT, help=f"the WebSocket port (default {DEFAULT_PORT})")
    p.add_argument("--view-host", default="127.0.0.1", help="the address it listens on (default 127.0.0.1)")
    p.add_argument("--log-level", default="INFO")
    add_zenoh_args(p)
    args = p.parse_args(argv)
    if not 0 < args.view_port < 65536:
        p.error(f"--view-port {args.view_port}: not a port")
    args.ids = fleet_ids(p, args)
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    ids = args.ids
    log = setup_logging(fleet_name("view", ids), args.log_level)
    try:
        import foxglove
        from foxglove.channels import FrameTransformsChannel, SceneUpdateChannel
    except ImportError:
        log.error("the live view needs the [view] extra: pip install 'tricopter-sitl[view]' (foxglove-sdk)")
        return 2
    from sitl.view import scene
    from sitl.view.fleet import SUBSCRIBED, FleetView, round_robin
    from tricopter_common.params import sitl_vehicle

    stop = StopFlag()
    ctx = foxglove.Context()
    try:
        server = foxglove.start_server(name="tricopter-sitl", host=args.view_host, port=args.view_port,
                                       capabilities=[foxglove.Capability.Time], context=ctx)
    except Exception as exc:  # the SDK's error for a port in use or an address it cannot bind
        log.error("the view cannot listen on %s:%d: %s", args.view_host, args.view_port, exc)
        return 2
    tf_ch = FrameTransformsChannel("/tf", context=ctx)
    tf_est_ch = FrameTransformsChannel("/tf_est", context=ctx)
    scene_ch = SceneUpdateChannel("/scene", context=ctx)
    plot_ch = {v: foxglove.Channel(scene.plot_topic(v), schema=scene.PLOT_SCHEMA, context=ctx) for v in ids}
    session = open_session(options_from_args(args, ids[0], "view"), log, stop=lambda: bool(stop))
    if session is None:
        server.stop()
        return 0
    events: queue.Queue[tuple[int, str, bytes]] = queue.Queue(QUEUE_MAX)
    lost = [0]

    def put(item: tuple[int, str, bytes]) -> None:
        try:
            events.put_nowait(item)
        except queue.Full:  # behind: dropped (the next frame shows the latest anyway)
            lost[0] += 1

    view = FleetView(ids, scene.VehicleGeometry.from_params(sitl_vehicle()))
    subs = [session.declare_subscriber(t.key(v), (lambda v_, n_: lambda s: put((v_, n_, s.payload.to_bytes())))(
        v, t.name)) for v in ids for t in SUBSCRIBED]
    log.info("live view of %d vehicle(s) on ws://%s:%d (Foxglove: Open connection, Foxglove WebSocket)",
             len(ids), args.view_host, server.port)
    from tricopter_common import messages as msg
    from tricopter_common import topics

    cmd = {v: session.declare_publisher(topics.COMMAND.key(v)) for v in ids}

    def ask(vid: int, command: msg.Command) -> None:  # the parameters (the fence's) and the lists, once heard
        rec = {"request_id": 0x7FE00000 + 2 * vid + (command == msg.Command.LIST_GET), "command": int(command)}
        cmd[vid].put(msg.encode(msg.Kind.COMMAND, rec, seq=0, t_ns=0, vehicle=vid))

    asked = {v: 0 for v in ids}
    frame = 0  # 50 Hz frames sent (the plots' round robin)
    scene_frame = 0  # 30 Hz scene frames (the slow entities' turn)
    next_ask = next_tf = next_scene = time.monotonic()
    try:
        while not stop:
            now = time.monotonic()
            if now >= next_ask:  # until each vehicle has answered (bounded: ASKS times)
                next_ask = now + ASK_EVERY_S
                for v, d in view.v.items():
                    if asked[v] < ASKS and not (d.params_heard and d.lists_heard):
                        asked[v] += 1
                        ask(v, msg.Command.PARAM_LIST)
                        ask(v, msg.Command.LIST_GET)
            deadline = min(next_tf, next_scene)
            for _ in range(QUEUE_MAX):  # what has arrived, until the next frame is due (bounded)
                try:
                    vid, name, payload = events.get(timeout=max(0.0, deadline - time.monotonic()))
                except queue.Empty:
                    break
                view.on(vid, name, payload)
                if time.monotonic() >= deadline:
                    break
            now = time.monotonic()
            if now >= next_tf:
                next_tf = now + TF_EVERY_S
                t = view.latest_t_s()
                if t == t:  # not NaN: something to show
                    server.broadcast_time(scene.sim_ns(t))
                for ch, tf in ((tf_ch, view.tf_all()), (tf_est_ch, view.tf_all(est=True))):
                    if tf is not None:  # one message for the whole fleet: the rate does not grow with it
                        ch.log(tf[1], log_time=scene.sim_ns(tf[0]))
                frame += 1
                for vid, t_s, values in view.plots(round_robin(ids, frame, PLOTS_PER_FRAME)):
                    plot_ch[vid].log(json.dumps(values, allow_nan=False).encode(), log_time=scene.sim_ns(t_s))
            if now >= next_scene:
                next_scene = now + SCENE_EVERY_S
                sc = view.scene(slow=scene_frame % SLOW_EVERY == 0)
                if sc is not None:
                    scene_ch.log(sc[1], log_time=scene.sim_ns(sc[0]))
                    scene_frame += 1
    finally:
        for s in subs:
            s.undeclare()
        session.close()
        server.stop()
        log.info("stopped; %d messages refused, %d dropped behind", view.drops, lost[0])
    return 0


if __name__ == "__main__":
    sys.exit(main())
