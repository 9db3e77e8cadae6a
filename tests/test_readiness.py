"""The launcher's view of a start (sitl/readiness.py), from decoded messages, without processes."""

from __future__ import annotations

import math

from sitl.readiness import Readiness
from tricopter_common.messages import Kernels, PlantMode


def status(kernels: Kernels = Kernels.HOLD, done=0, total=29, age=math.inf) -> dict:
    return {"kernels": int(kernels), "kernels_done": done, "kernels_total": total, "state_age_s": age}


def plant(mode=PlantMode.BOOTING, done=0, total=34, text=b"compiling kernels (first start only)") -> dict:
    return {"mode": int(mode), "kernels_done": done, "kernels_total": total, "text": text}


def test_a_start_in_order_with_what_it_waits_for():
    r = Readiness.of([0], bridge=True)
    v = r.vehicles[0]
    assert "autopilot" in v.waiting_for() and not r.kernels_left()
    r.on_status(0, status(Kernels.COMPILING, done=3), 0.5)
    assert "plant" in v.waiting_for()
    r.on_plant_status(0, plant(done=10), 0.6)
    assert r.kernels_left() and "plant's kernels (10/34)" in v.waiting_for()
    assert "plant 10/34, autopilot 3/29" in r.progress_line()
    r.on_plant_status(0, plant(PlantMode.PACED, 34, 34), 5.0)
    assert "autopilot's kernels (3/29)" in v.waiting_for()
    r.on_status(0, status(Kernels.HOLD, 29, 29), 6.0)
    assert not r.kernels_left() and "states" in v.waiting_for()
    r.on_status(0, status(Kernels.HOLD | Kernels.COMPILING, 5, 41, age=0.01), 6.5)  # the flight kernels compile
    assert "bridge" in v.waiting_for() and not r.all_ready() and v.flight_compiling()
    r.on_link(0, {"ready": 1}, 7.0)
    assert r.all_ready() and v.ready_at == 7.0 and v.flight_at is None
    r.on_status(0, status(Kernels.HOLD | Kernels.FLIGHT, 41, 41, age=0.01), 30.0)
    assert v.flight_at == 30.0


def test_a_warm_start_loads_and_is_not_called_a_compile():
    r = Readiness.of([0], bridge=True)
    r.on_plant_status(0, plant(done=10, text=b"loading kernels"), 0.3)
    r.on_status(0, status(Kernels(0), done=5), 0.3)
    assert not r.kernels_left()  # loading from the JIT cache: no "compiling" to show
    r.on_status(0, status(Kernels.HOLD, 29, 29, age=0.01), 1.0)
    assert not r.vehicles[0].flight_compiling()


def test_without_a_bridge_and_with_a_stale_state():
    r = Readiness.of([3, 4], bridge=False)
    r.on_status(3, status(Kernels.HOLD, 29, 29, age=0.01), 1.0)
    assert r.vehicles[3].ready_at == 1.0 and not r.all_ready()
    r.on_status(4, status(Kernels.HOLD, 29, 29, age=2.0), 1.0)  # states stopped: not ready
    assert r.vehicles[4].ready_at is None and "states" in r.vehicles[4].waiting_for()
    r.on_status(99, status(Kernels.HOLD, age=0.0), 1.0)  # another vehicle's: ignored
    assert set(r.vehicles) == {3, 4}


def test_changed_says_when_something_moved():
    r = Readiness.of([0], bridge=False)
    r.on_plant_status(0, plant(done=1), 0.1)
    assert r.changed
    r.changed = False
    r.on_plant_status(0, plant(done=1), 0.2)
    assert not r.changed
    r.on_plant_status(0, plant(done=2), 0.3)
    assert r.changed
