#!/usr/bin/env python3
"""Check a containerized SITL vehicle's live view from the host, as Foxglove connects to it.

    python docker/view_check.py [--vehicle-id N] [--url ws://127.0.0.1:8765] [--timeout 20]

Connects to the published port of the compose file's `view` service (or the one-container image
run with VIEW_PORT) with the Foxglove WebSocket protocol's test client (tests/foxglove_ws_client.py:
subprotocol foxglove.sdk.v1), lists the advertised channels, subscribes to them and decodes the
frame tree, the scene, the vehicle's plots and the server's simulated time. Passes when vehicle N's
base_N (and base_N_est) has a finite pose in /tf (/tf_est) with a unit quaternion, a landed vehicle is at the
landed height (--landed), the scene has the vehicle's entities, the plots are JSON with the mode,
and the server's time moves. Every wait is bounded. Prints one line per check; exits 0 when every
check passed, 1 otherwise. Needs `websockets` and `protobuf` (the project's [test] extra).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from foxglove_ws_client import FoxgloveClient  # a test helper, not a package (hence sys.path above)

Z0 = 0.15  # height of the body origin above the ground when landed [m] (docker/flight_check.py)


def base_pose(tf_msg, frame: str) -> tuple[tuple[float, float, float], tuple[float, float, float, float]] | None:
    """(translation, rotation w x y z) of ``frame`` in a foxglove.FrameTransforms message, or None."""
    for t in tf_msg.transforms:
        if t.child_frame_id == frame:
            return ((t.translation.x, t.translation.y, t.translation.z),
                    (t.rotation.w, t.rotation.x, t.rotation.y, t.rotation.z))
    return None


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--vehicle-id", type=int, default=0)
    ap.add_argument("--url", default="ws://127.0.0.1:8765")
    ap.add_argument("--timeout", type=float, default=20.0, help="seconds for each wait (default 20)")
    ap.add_argument("--landed", action="store_true", help="the vehicle is on the ground: check its height")
    a = ap.parse_args(argv)
    vid, t0 = a.vehicle_id, time.monotonic()
    failed: list[str] = []

    def check(name: str, ok: bool, detail: str = "") -> None:
        print(f"[{time.monotonic() - t0:6.1f} s] {'ok  ' if ok else 'FAIL'} {name}{': ' + detail if detail else ''}",
              flush=True)
        if not ok:
            failed.append(name)

    topics = ["/tf", "/tf_est", "/scene", f"/vehicle_{vid}/plot"]
    try:
        with FoxgloveClient(a.url, open_timeout_s=a.timeout) as c:
            check("connect", c.subprotocol == "foxglove.sdk.v1", f"{a.url}, subprotocol {c.subprotocol}")
            try:
                chans = c.wait_for_topics(topics, a.timeout)
            except AssertionError as exc:
                check("channels", False, str(exc))
                return 1
            info = c.received.server_info or {}
            check("channels", True, ", ".join(f"{t} ({ch.schema_name or ch.encoding})" for t, ch in chans.items())
                  + f"; server {info.get('name')!r}, capabilities {info.get('capabilities')}")
            c.subscribe(ch.id for ch in chans.values())
            ts = c.received.times_ns  # the server's simulated time: it moves with the plant's
            got = c.wait_until(lambda: all(c.messages_on(t) for t in topics) and len(ts) >= 2 and ts[-1] > ts[0],
                               a.timeout)
            counts = {t: len(c.messages_on(t)) for t in topics}
            check("messages", got, f"{counts}, {len(c.received.times_ns)} time messages")
            if not got:
                return 1
            for topic, frame in (("/tf", f"base_{vid}"), ("/tf_est", f"base_{vid}_est")):
                pose = base_pose(c.decoded(topic)[-1][1], frame)
                ok = pose is not None and all(map(math.isfinite, pose[0] + pose[1])) \
                    and abs(math.hypot(*pose[1]) - 1.0) < 1e-6
                if ok and a.landed and topic == "/tf":
                    ok = abs(pose[0][2] - Z0) < 0.05
                check(f"{topic} {frame}", ok, "no such frame" if pose is None else
                      f"ENU ({pose[0][0]:.3f}, {pose[0][1]:.3f}, {pose[0][2]:.3f}) m, "
                      f"q ({', '.join(f'{v:.3f}' for v in pose[1])})")
            scene = c.decoded("/scene")[-1][1]
            mine = (f"base_{vid}", f"va_{vid}_", f"outer_{vid}_")
            ours = [e.id for e in scene.entities if e.frame_id.startswith(mine)]
            check("/scene", bool(ours), f"{len(scene.entities)} entities, {len(ours)} in vehicle {vid}'s frames")
            plot = c.decoded(f"/vehicle_{vid}/plot")[-1][1]
            check(f"/vehicle_{vid}/plot", isinstance(plot, dict) and "mode" in plot,
                  f"{len(plot)} fields, mode {plot.get('mode')!r}" if isinstance(plot, dict) else repr(plot)[:80])
            check("simulated time", ts[-1] > ts[0], f"{ts[0] / 1e9:.3f} -> {ts[-1] / 1e9:.3f} s")
    except (OSError, TimeoutError) as exc:
        check("connect", False, f"{a.url}: {exc}")
    if failed:
        print(f"view check FAILED: {', '.join(failed)}", flush=True)
        return 1
    print(f"view check passed in {time.monotonic() - t0:.1f} s", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
