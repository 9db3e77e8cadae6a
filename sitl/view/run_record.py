"""The recording of a one-process run: an ``.mcap`` that Foxglove opens offline (issue 26).

``tricopter-sim paper-fig2 --mcap FILE`` and ``tricopter-sim replay DIR --run K --mcap FILE`` write
the run's arrays here with the live view's channels (docs/view.md), built by sitl/view/scene.py:

- ``/tf`` (foxglove.FrameTransforms): the truth's tree ``world -> base_N -> va_N_i`` and ``world ->
  ref_N`` of the reference where the run has one;
- ``/scene`` (foxglove.SceneUpdate): the vehicle's entities (base, rotor discs, gimbal rings, thrust
  arrows, the reference's ghost) and its trail;
- ``/vehicle_N/plot`` (JSON, vplot.PLOT_SCHEMA): vplot.plot_values.

Every message's log time is the simulated time of its sample (scene.sim_ns). The rates are on simulated
time, by decimation of the run's own time step: /tf and the plot at 50 Hz (every 20th sample of a 1 kHz
run), /scene at 25 Hz (every 40th). Samples with a non-finite state (the end of a diverged run) are left
out, as the live view refuses them.

**The SDK** (``foxglove-sdk``, the ``[view]`` extra) is imported by :func:`require_sdk` only, which
:func:`record_run` calls: importing this module needs only numpy, and ``tricopter-sim`` imports it
only when ``--mcap`` is given.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from sitl.view import plot as vplot
from sitl.view import scene
from tricopter_common.layout import N_STATE, N_VA, REF_SIZE, STATE

if TYPE_CHECKING:
    from sitl.scenario import RunResult

TF_HZ = 50.0  # /tf and the plot channel, of simulated time
SCENE_HZ = 25.0  # /scene, of simulated time
EXTRA_HINT = "pip install -e '.[view]' (the Foxglove SDK, foxglove-sdk)"


class ViewExtraMissing(ImportError):
    """The Foxglove SDK (the [view] extra) is not importable."""


def require_sdk() -> Any:
    """The ``foxglove`` module, or :class:`ViewExtraMissing` naming the extra to install."""
    try:
        import foxglove
        import foxglove.channels
    except ImportError as exc:
        raise ViewExtraMissing(f"an .mcap recording needs the [view] extra: {EXTRA_HINT}") from exc
    return foxglove


def decimation(t_s: ArrayLike, rate_hz: float) -> int:
    """Every how many samples of a run on the time grid ``t_s`` make ``rate_hz`` (at least 1): the
    period over the run's own time step, rounded (1 kHz: 20 for 50 Hz, 40 for 25 Hz)."""
    t = np.asarray(t_s, dtype=float)
    if t.size < 2:
        return 1
    dt = float(t[-1] - t[0]) / (t.size - 1)
    if not (math.isfinite(dt) and dt > 0.0):
        raise ValueError(f"the run's times are not increasing (mean step {dt!r} s)")
    return max(1, int(round((1.0 / rate_hz) / dt)))


def _rows(name: str, a: ArrayLike | None, n: int, width: int) -> np.ndarray | None:
    if a is None:
        return None
    a = np.asarray(a, dtype=float)
    if a.shape[0] != n:
        raise ValueError(f"{name}: {a.shape[0]} rows for {n} samples")
    a = a.reshape(n, -1)
    if a.shape[1] != width:
        raise ValueError(f"{name}: {a.shape[1]} values per sample, expected {width}")
    return a


def record_run(path: str | os.PathLike[str], t_s: ArrayLike, y: ArrayLike, r: ArrayLike | None = None,
               thrust_n: ArrayLike | None = None, va_axis_ref_b: ArrayLike | None = None, vehicle: int = 0, *,
               geom: scene.VehicleGeometry | None = None, tf_hz: float = TF_HZ,
               scene_hz: float = SCENE_HZ) -> dict[str, int]:
    """Write a run to the MCAP file ``path`` (replaced if it exists); returns the messages per channel.

    ``t_s`` (n,) the simulated times [s] on a uniform grid, ``y`` (n, N_STATE) the truth's states, ``r``
    (n, REF_SIZE) the reference samples (None: no reference frame or ghost), ``thrust_n`` (n, 3) the
    rotor thrusts to draw and plot [N] (None, or a non-finite row: the plant's b_F (m_omega_i . e3)^2),
    ``va_axis_ref_b`` (n, 3, 3) the VA axis references q_i,d in the base frame (None, or a non-finite
    row: no VA errors in the plot). ``geom``: the vehicle drawn (default Section V's, whose geometry the
    SITL vehicle shares). The file is written beside ``path`` and moved there when complete."""
    foxglove = require_sdk()
    from foxglove.channels import FrameTransformsChannel, SceneUpdateChannel

    t = np.asarray(t_s, dtype=float).reshape(-1)
    n = t.size
    if n == 0:
        raise ValueError("an empty run: nothing to record")
    ys = _rows("y", y, n, N_STATE)
    assert ys is not None  # y is not None
    rs = _rows("r", r, n, REF_SIZE)
    fs = _rows("thrust_n", thrust_n, n, N_VA)
    qds = _rows("va_axis_ref_b", va_axis_ref_b, n, 3 * N_VA)
    if geom is None:
        from tricopter_common.params import paper_vehicle

        geom = scene.VehicleGeometry.from_params(paper_vehicle())
    every_tf, every_scene = decimation(t, tf_hz), decimation(t, scene_hz)
    tf_idx = set(range(0, n, every_tf))
    scene_idx = set(range(0, n, every_scene))
    plot_topic = vplot.plot_topic(vehicle)
    counts = {scene.TOPIC_TF: 0, scene.TOPIC_SCENE: 0, plot_topic: 0}

    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp")
    ctx = foxglove.Context()
    writer = foxglove.open_mcap(tmp, context=ctx, allow_overwrite=True)
    done = False
    try:
        tf_ch = FrameTransformsChannel(scene.TOPIC_TF, context=ctx)
        scene_ch = SceneUpdateChannel(scene.TOPIC_SCENE, context=ctx)
        plot_ch = foxglove.Channel(plot_topic, schema=vplot.PLOT_SCHEMA, context=ctx)
        trail = scene.Trail()
        rotvec_prev: list[float] | None = None
        for k in sorted(tf_idx | scene_idx):
            yk = ys[k]
            if not np.all(np.isfinite(yk)):
                continue
            tk = float(t[k])
            ns = scene.sim_ns(tk)
            rk = None if rs is None else rs[k]
            fk = None if fs is None or not np.all(np.isfinite(fs[k])) else fs[k]
            qdk = None if qds is None or not np.all(np.isfinite(qds[k])) else qds[k].reshape(N_VA, 3)
            trail.update(tk, yk[STATE.X])
            if k in tf_idx:
                tf_ch.log(scene.frame_transforms(scene.vehicle_transforms(vehicle, tk, yk, geom, r=rk)), log_time=ns)
                values = vplot.plot_values(vehicle, tk, yk, geom, r=rk, thrust_n=fk, va_axis_ref_b=qdk,
                                           rotvec_prev_rad=rotvec_prev)
                rotvec_prev = values["rotvec_rad"] if None not in values["rotvec_rad"] else None
                plot_ch.log(json.dumps(values, allow_nan=False).encode(), log_time=ns)
                counts[scene.TOPIC_TF] += 1
                counts[plot_topic] += 1
            if k in scene_idx:
                scene_ch.log(scene.scene_update(scene.vehicle_entities(vehicle, tk, yk, geom, thrust_n=fk, r=rk,
                                                                       trail=trail)), log_time=ns)
                counts[scene.TOPIC_SCENE] += 1
        writer.close()
        os.replace(tmp, path)
        done = True
    finally:
        if not done:
            with contextlib.suppress(Exception):  # already closed, or the failure was the writer's own
                writer.close()
            tmp.unlink(missing_ok=True)
    return counts


def run_arrays(res: RunResult) -> dict[str, Any]:
    """:func:`record_run`'s keyword arrays of a RunResult (sitl/scenario.py): the reference samples and,
    from the controller's aux (autopilot/controller.py), the thrusts |f_i,d| (AUX_F) and the VA axis
    references q_i,d (AUX_QD) of each period it flew.

    A period whose aux is all zeros did not fly (the controller held), and a run without any such
    period (the faults campaign, flown through ManagedLoop, logs no aux, and its ``refs`` are the hold
    point its outcome is judged against, not a reference the autopilot flew) records no reference,
    and thrusts from the plant's rotor speeds."""
    from autopilot.controller import AUX_F, AUX_QD

    aux = np.asarray(res.aux, dtype=float)
    n = np.asarray(res.t).size
    if aux.ndim != 2 or aux.shape[0] != n:
        return {"r": None, "thrust_n": None, "va_axis_ref_b": None}
    f_d = aux[:, AUX_F:AUX_F + 3 * N_VA].reshape(n, N_VA, 3)
    flew = np.any(aux != 0.0, axis=1)
    if not np.any(flew):
        return {"r": None, "thrust_n": None, "va_axis_ref_b": None}
    thrust = np.linalg.norm(f_d, axis=2)
    qd = aux[:, AUX_QD:AUX_QD + 3 * N_VA].reshape(n, N_VA, 3).copy()
    thrust[~flew] = np.nan
    qd[~flew] = np.nan
    return {"r": res.refs, "thrust_n": thrust, "va_axis_ref_b": qd}


def record_result(path: str | os.PathLike[str], res: RunResult, vehicle: int = 0,
                  geom: scene.VehicleGeometry | None = None) -> dict[str, int]:
    """:func:`record_run` of a RunResult with its diagnostics (:func:`run_arrays`)."""
    return record_run(path, res.t, res.y, vehicle=vehicle, geom=geom, **run_arrays(res))
