"""A flight's recording: the live view's channels (docs/view.md) written to an .mcap beside its ULog.

:class:`FlightRecording` takes one vehicle's Zenoh messages as the flight logger receives them and
writes, on simulated time: ``/tf`` and ``/vehicle_N/plot`` at every truth message (50 Hz of simulated
time), ``/tf_est`` at every estimate, ``/scene`` at every other truth message (25 Hz); every
message's log time is the simulated time of its data, so each channel's log times rise. Foxglove and
Lichtblick open the file offline. The SDK (the ``[view]`` extra) is imported only when a recording
is made; :func:`available` says whether it can be.
"""

from __future__ import annotations

from pathlib import Path

from sitl.view import plot as vplot
from sitl.view import scene
from sitl.view.fleet import FleetView
from tricopter_common import topics

SCENE_EVERY = 2  # truth messages per scene (50 Hz -> 25 Hz)
RECORDED = (topics.TELEMETRY, topics.ESTIMATE, topics.STATUS, topics.VIEW, topics.LISTS, topics.PARAM)


def available() -> bool:
    """Can a recording be made here (the Foxglove SDK importable)?"""
    from sitl.view import sdk_available

    return sdk_available()


class FlightRecording:
    """One vehicle's recording of one flight, in ``path`` (created; never overwritten)."""

    def __init__(self, path: Path, vid: int, geom: scene.VehicleGeometry) -> None:
        import foxglove
        from foxglove.channels import FrameTransformsChannel, SceneUpdateChannel

        self.path, self.vid = Path(path), vid
        self.ctx = foxglove.Context()
        self._writer = foxglove.open_mcap(str(self.path), context=self.ctx, allow_overwrite=False)
        self._tf = FrameTransformsChannel("/tf", context=self.ctx)
        self._tf_est = FrameTransformsChannel("/tf_est", context=self.ctx)
        self._scene = SceneUpdateChannel("/scene", context=self.ctx)
        self._plot = foxglove.Channel(vplot.plot_topic(vid), schema=vplot.PLOT_SCHEMA, context=self.ctx)
        self.view = FleetView([vid], geom)
        self.counts = {"/tf": 0, "/tf_est": 0, "/scene": 0, vplot.plot_topic(vid): 0}
        self._n_truth = 0
        self._last = {"/tf": -1, "/tf_est": -1}  # the log time last written (a repeat is not written again)

    def on(self, topic: str, payload: bytes) -> None:
        """One message of this vehicle's ``topic`` (a name of :data:`RECORDED`)."""
        v = self.view
        v.on(self.vid, topic, payload)
        if topic == topics.TELEMETRY.name:
            for t_s, m in v.tf():
                self._log(self._tf, "/tf", t_s, m)
            for _, t_s, values in v.plots():
                self._plot.log(values, log_time=scene.sim_ns(t_s))
                self.counts[vplot.plot_topic(self.vid)] += 1
            self._n_truth += 1
            if self._n_truth % SCENE_EVERY == 1:
                sc = v.scene()
                if sc is not None:
                    self._scene.log(sc[1], log_time=scene.sim_ns(sc[0]))
                    self.counts["/scene"] += 1
        elif topic == topics.ESTIMATE.name:
            for t_s, m in v.tf_est():
                self._log(self._tf_est, "/tf_est", t_s, m)

    def _log(self, ch, name: str, t_s: float, m) -> None:
        ns = scene.sim_ns(t_s)
        if ns <= self._last[name]:  # the same state again (or an older one): its time is written already
            return
        self._last[name] = ns
        ch.log(m, log_time=ns)
        self.counts[name] += 1

    def close(self) -> None:
        self._writer.close()
