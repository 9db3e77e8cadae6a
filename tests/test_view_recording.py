"""The flight logger's recordings (sitl/view/record.py through sitl/logger.py FleetLogger): each
flight's .mcap beside its ULog, the live view's channels on simulated time, read back with the
`mcap` package's reader; removed with its log; and a recording that cannot be made leaves the ULog."""

from __future__ import annotations

import datetime as dt
import logging

import numpy as np
from mcap.reader import make_reader

from sitl.logger import FleetLogger
from tests.foxglove_ws_client import protobuf_class
from tricopter_common import messages as msg
from tricopter_common import so3, storage, topics
from tricopter_common.layout import N_STATE, REF, REF_SIZE, STATE
from tricopter_common.messages import FlightMode
from tricopter_common.params import HomePosition

LOG = logging.getLogger("test")
T0 = dt.datetime(2026, 12, 25, 9, 0, 0, tzinfo=dt.UTC)


def _status(t_s: float, armed: bool) -> bytes:
    rec = np.zeros((), msg.PAYLOADS[msg.Kind.STATUS])
    rec["mode"], rec["armed"], rec["x_ref"], rec["q_ref"] = int(FlightMode.HOLD), int(armed), (0, 0, 1), (1, 0, 0, 0)
    return msg.encode(msg.Kind.STATUS, rec, seq=0, t_ns=round(t_s * 1e9), vehicle=3)


def _y(k: int) -> np.ndarray:
    y = np.zeros(N_STATE)
    y[STATE.X] = (0.01 * k, 0.0, 1.0)
    y[STATE.Q] = so3.rot_to_quat(so3.rot_x(0.05 * k))  # rolling through upside down
    for i in range(3):
        o = STATE.va(i)
        y[o:o + 4] = (1.0, 0.0, 0.0, 0.0)
    return y


def _state(t_s: float, y: np.ndarray) -> bytes:
    return msg.encode(msg.Kind.STATE, {"y": y}, seq=0, t_ns=round(t_s * 1e9), vehicle=3)


def _view(t_s: float) -> bytes:
    r = np.zeros(REF_SIZE)
    r[REF.X], r[REF.Q] = (0.0, 0.0, 1.0), (1.0, 0.0, 0.0, 0.0)
    return msg.encode(msg.Kind.VIEW, {"r": r, "aux": np.ones(msg.VIEW_AUX_SIZE), "flew": 1}, seq=0,
                      t_ns=round(t_s * 1e9), vehicle=3)


def test_a_flight_s_recording_has_the_view_s_channels_on_simulated_time_and_goes_with_its_log(tmp_path):
    fl = FleetLogger(tmp_path, [3], HomePosition(), LOG, utc_now=lambda: T0, record=True)
    n, t0 = 100, 2.0  # 2 s of a flight at 50 Hz
    fl.on(3, topics.STATUS.name, _status(t0, True))
    for k in range(n):
        t = t0 + 0.02 * (k + 1)
        fl.on(3, topics.VIEW.name, _view(t))
        fl.on(3, topics.TELEMETRY.name, _state(t, _y(k)))
        fl.on(3, topics.ESTIMATE.name, _state(t, _y(k)))
        fl.on(3, topics.ESTIMATE.name, _state(t, _y(k)))  # the same estimate twice: written once
    fl.on(3, topics.STATUS.name, _status(t0 + 0.02 * (n + 1), False))
    (log,) = fl.closed
    path = log.with_suffix(".mcap")
    assert path.exists() and not fl.recordings
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        chans = {c.topic: c for c in summary.channels.values()}
        schemas = summary.schemas
        assert {t: schemas[c.schema_id].name for t, c in chans.items()} == {
            "/tf": "foxglove.FrameTransforms", "/tf_est": "foxglove.FrameTransforms", "/scene": "foxglove.SceneUpdate",
            "/vehicle_3/plot": "tricopter.Plot"}
        counts = {chans_t: summary.statistics.channel_message_counts[c.id] for chans_t, c in chans.items()}
        assert counts == {"/tf": n, "/tf_est": n, "/scene": n // 2, "/vehicle_3/plot": n}
        times: dict[str, list[int]] = {t: [] for t in chans}
        base_checked = 0
        for schema, channel, message in reader.iter_messages():
            times[channel.topic].append(message.log_time)
            if channel.topic == "/tf":
                m = protobuf_class(schema.name, schema.data).FromString(message.data)
                tr = next(t for t in m.transforms if t.child_frame_id == "base_3")
                k = round((message.log_time * 1e-9 - t0) / 0.02) - 1
                y = _y(k)
                assert np.allclose([tr.translation.x, tr.translation.y, tr.translation.z], y[STATE.X])
                q = np.array([tr.rotation.w, tr.rotation.x, tr.rotation.y, tr.rotation.z])
                assert np.allclose(q, y[STATE.Q]) or np.allclose(q, -y[STATE.Q])
                base_checked += 1
        assert base_checked == n
        for t, ts in times.items():
            assert ts == sorted(ts) and ts[0] >= round((t0 + 0.02) * 1e9), t  # monotonic, simulated time
        assert times["/tf"] == [round((t0 + 0.02 * (k + 1)) * 1e9) for k in range(n)]
    # the log's removal (LOG_ERASE, the bound) takes its recording
    assert storage.remove_log(log) and not path.exists()


def test_without_a_recording_the_log_goes_on(tmp_path):
    """A recording that cannot be made (here: its file is a directory) is told, and the ULog is written."""
    fl = FleetLogger(tmp_path, [3], HomePosition(), LOG, utc_now=lambda: T0, record=True)
    target = storage.new_log_path(storage.flight_log_dir(tmp_path, 3), T0).with_suffix(".mcap")
    target.mkdir(parents=True)
    fl.on(3, topics.STATUS.name, _status(1.0, True))
    fl.on(3, topics.TELEMETRY.name, _state(1.02, _y(0)))
    fl.on(3, topics.STATUS.name, _status(1.04, False))
    (log,) = fl.closed
    assert log.exists() and log.stat().st_size > 0 and not fl.recordings
