"""The recordings of one-process runs (issue 26): `tricopter-sim paper-fig2 --mcap FILE` and `replay --mcap`.

The CLI runs in this process (sitl.sim_cli.main) on a short paper-fig2; the .mcap it writes is read back
with the ``mcap`` package: every channel with its schema and encoding, the message counts of the rates on
simulated time (/tf and the plot 50 Hz, /scene 25 Hz), log times monotonic per channel and equal to the
run's sample times, the base's transform and the reference's equal to the run's y and r at those times,
the thrusts its controller's |f_i,d|. Without the SDK (the [view] extra) --mcap is a clear error that
writes nothing, and without --mcap the CLI does not import the SDK.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import mcap.reader as mcap_reader
import numpy as np
import pytest

from autopilot.controller import AUX_F, AUX_QD
from plant.state import make_state
from sitl.scenario import PaperRun, run_paper
from sitl.sim_cli import main as sim_main
from sitl.view import plot as vplot
from sitl.view import run_record, scene
from tests.foxglove_ws_client import protobuf_class
from tricopter_common.layout import REF, STATE

ROOT = Path(__file__).resolve().parents[1]
DURATION_S = 2.0
TF, SCENE, PLOT = scene.TOPIC_TF, scene.TOPIC_SCENE, vplot.plot_topic(0)
SCHEMAS = {TF: ("foxglove.FrameTransforms", "protobuf", "protobuf"),
           SCENE: ("foxglove.SceneUpdate", "protobuf", "protobuf"),
           PLOT: ("tricopter.Plot", "jsonschema", "json")}


def read_mcap(path: Path):
    """(summary, {topic: [(log_time, schema, message data)]}) in the file's order."""
    out: dict[str, list] = {}
    with open(path, "rb") as fh:
        reader = mcap_reader.make_reader(fh)
        summary = reader.get_summary()
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            assert message.publish_time == message.log_time
            out.setdefault(channel.topic, []).append((message.log_time, schema, message.data))
    return summary, out


def decode(schema, data: bytes):
    return protobuf_class(schema.name, schema.data).FromString(data)


def check_channels(summary, msgs) -> None:
    channels = {c.topic: c for c in summary.channels.values()}
    assert set(channels) == set(SCHEMAS) == set(msgs)
    for topic, (name, schema_encoding, encoding) in SCHEMAS.items():
        c = channels[topic]
        s = summary.schemas[c.schema_id]
        assert (s.name, s.encoding, c.message_encoding) == (name, schema_encoding, encoding), topic
        assert summary.statistics.channel_message_counts[c.id] == len(msgs[topic]), topic
        times = [m[0] for m in msgs[topic]]
        assert times == sorted(times) and len(set(times)) == len(times), topic  # monotonic per channel


def transforms(schema, data: bytes) -> dict[str, object]:
    return {t.child_frame_id: t for t in decode(schema, data).transforms}


def tf_pose(t) -> tuple[np.ndarray, np.ndarray]:
    return (np.array([t.translation.x, t.translation.y, t.translation.z]),
            np.array([t.rotation.w, t.rotation.x, t.rotation.y, t.rotation.z]))


@pytest.fixture(scope="module")
def paper(tmp_path_factory):
    """`paper-fig2 --duration 2 --mcap F` through the CLI, and the same run (deterministic) in arrays."""
    d = tmp_path_factory.mktemp("paper")
    path = d / "rec" / "fig2.mcap"  # its directory made, as --out's is
    rc = sim_main(["paper-fig2", "--out", str(d / "out"), "--duration", str(DURATION_S), "--no-figure",
                   "--no-progress", "--mcap", str(path)])
    assert rc == 0
    res = run_paper(PaperRun(duration_s=DURATION_S), progress=False)
    return path, res


def test_paper_fig2_mcap_has_the_live_views_channels_at_their_rates(paper) -> None:
    path, res = paper
    summary, msgs = read_mcap(path)
    check_channels(summary, msgs)
    dt = float(res.t[1] - res.t[0])
    assert dt == pytest.approx(1e-3)
    for topic, hz in ((TF, 50.0), (PLOT, 50.0), (SCENE, 25.0)):
        n = len(msgs[topic])
        assert abs(n - DURATION_S * hz) <= 1, (topic, n)
        every = round(1.0 / hz / dt)  # 20 and 40 samples of the 1 kHz run
        assert [m[0] for m in msgs[topic]] == [scene.sim_ns(t) for t in res.t[::every]], topic
    assert not path.with_name(f".{path.name}.tmp").exists()


def test_paper_fig2_mcap_poses_are_the_runs(paper) -> None:
    path, res = paper
    _, msgs = read_mcap(path)
    by_ns = {scene.sim_ns(t): k for k, t in enumerate(res.t)}
    for ns, schema, data in msgs[TF]:
        k = by_ns[ns]
        tr = transforms(schema, data)
        assert set(tr) == {"base_0", "ref_0", *(f"{k}_0_{i}" for k in ("va", "outer") for i in range(3))}
        base = tr["base_0"]
        assert base.parent_frame_id == "world"
        assert base.timestamp.seconds * 1_000_000_000 + base.timestamp.nanos == ns
        p, q = tf_pose(base)
        assert np.allclose(p, res.y[k, STATE.X], rtol=0, atol=1e-12)
        qy = res.y[k, STATE.Q] / np.linalg.norm(res.y[k, STATE.Q])
        assert np.allclose(q, qy, rtol=0, atol=1e-12)
        p_d, q_d = tf_pose(tr["ref_0"])
        assert np.allclose(p_d, res.refs[k, REF.X], atol=1e-12)
        assert abs(abs(float(q_d @ res.refs[k, REF.Q])) - 1.0) < 1e-12
    for ns, _, data in msgs[PLOT]:  # the plot: the controller's thrusts and VA references
        k = by_ns[ns]
        v = json.loads(data)
        assert v["t_s"] == pytest.approx(res.t[k], abs=1e-12) and v["vehicle"] == 0
        f_d = np.linalg.norm(res.aux[k, AUX_F:AUX_F + 9].reshape(3, 3), axis=1)
        assert np.allclose(v["thrust_n"], f_d, atol=1e-12)
        q_d = res.aux[k, AUX_QD:AUX_QD + 9].reshape(3, 3)
        axis = [res.y[k, STATE.va(i):STATE.va(i) + 4] for i in range(3)]
        assert v["va_psi"] is not None and len(v["va_psi"]) == 3
        for i in range(3):  # Psi_i = 1 - q_i . q_i,d, q_i = Q_i e3
            w, x, y, z = axis[i] / np.linalg.norm(axis[i])
            q_i = np.array([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)])
            assert v["va_psi"][i] == pytest.approx(1.0 - float(q_i @ q_d[i]), abs=1e-9)
        assert v["psi"] == pytest.approx(res.series["psi"][k], abs=1e-9)
    assert msgs[PLOT][0][0] == 0 and json.loads(msgs[PLOT][0][2])["e_x_norm_m"] == pytest.approx(math.sqrt(6.0))
    last_ns, schema, data = msgs[SCENE][-1]
    k = by_ns[last_ns]
    ents = {e.id: e for e in decode(schema, data).entities}
    assert set(ents) == {"base_0", "ref_0", "trail_0",
                         *(f"{k}_0_{i}" for k in ("va", "outer", "thrust") for i in range(3))}
    f_d = np.linalg.norm(res.aux[k, AUX_F:AUX_F + 9].reshape(3, 3), axis=1)
    for i in range(3):  # each thrust arrow |f_i,d| * 0.05 m/N long
        a = ents[f"thrust_0_{i}"].arrows[0]
        assert a.shaft_length + a.head_length == pytest.approx(f_d[i] * scene.THRUST_SCALE_M_PER_N, abs=1e-9)
    trail = [(p.x, p.y, p.z) for p in ents["trail_0"].lines[0].points]
    assert len(trail) > 10 and np.allclose(trail[-1], res.y[k, STATE.X], atol=scene.Trail().min_step_m)


def test_without_the_sdk_mcap_is_a_clear_error_that_writes_nothing(tmp_path, monkeypatch, capsys) -> None:
    monkeypatch.setitem(sys.modules, "foxglove", None)  # import foxglove: ImportError
    out, path = tmp_path / "out", tmp_path / "run.mcap"
    rc = sim_main(["paper-fig2", "--out", str(out), "--duration", "1", "--no-progress", "--mcap", str(path)])
    err = capsys.readouterr().err
    assert rc == 2 and "pip install -e '.[view]'" in err and "[view] extra" in err and "Traceback" not in err
    rc = sim_main(["replay", str(tmp_path / "campaign"), "--run", "0", "--mcap", str(path)])
    assert rc == 2 and "pip install -e '.[view]'" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


def test_mcap_paths_are_checked_before_the_run(tmp_path, capsys) -> None:
    (tmp_path / "a_file").write_text("x")
    for mcap, what in ((tmp_path, "is a directory"), (tmp_path / "a_file" / "run.mcap", "is not a directory"),
                       (tmp_path / "out", "is the --out directory")):
        rc = sim_main(["paper-fig2", "--out", str(tmp_path / "out"), "--duration", "1", "--no-progress",
                       "--mcap", str(mcap)])
        assert rc == 2 and what in capsys.readouterr().err, mcap
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a_file"]


def test_without_mcap_the_cli_does_not_import_the_sdk(tmp_path) -> None:
    code = ("import sys; from sitl.sim_cli import main; "
            f"rc = main(['paper-fig2', '--out', {str(tmp_path / 'o')!r}, '--duration', '0.1', '--no-figure', "
            "'--no-progress']); print(rc, 'foxglove' in sys.modules)")
    p = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    assert p.stdout.strip().splitlines()[-1] == "0 False"


def test_record_run_decimates_by_the_runs_step_and_leaves_out_non_finite_states(tmp_path) -> None:
    n = 101  # 0.2 s at 500 Hz: /tf every 10th sample, /scene every 20th
    t = np.arange(n) * 0.002
    y = np.array([make_state(x=(0.5 * tk, 0.0, 1.0)) for tk in t])
    y[95:] = np.nan  # a diverged end
    counts = run_record.record_run(tmp_path / "r.mcap", t, y, vehicle=3)
    assert counts == {TF: 10, SCENE: 5, "/vehicle_3/plot": 10}  # samples 0..90 and 0..80
    summary, msgs = read_mcap(tmp_path / "r.mcap")
    assert [m[0] for m in msgs[TF]] == [scene.sim_ns(tk) for tk in t[0:91:10]]
    assert [m[0] for m in msgs[SCENE]] == [scene.sim_ns(tk) for tk in t[0:81:20]]
    tr = transforms(*msgs[TF][-1][1:])
    # no reference: no ref frame
    assert set(tr) == {"base_3", *(f"{k}_3_{i}" for k in ("va", "outer") for i in range(3))}
    with pytest.raises(ValueError, match="rows"):
        run_record.record_run(tmp_path / "bad.mcap", t, y[:50])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.mcap"]


def test_replay_mcap_records_the_replayed_run(tmp_path, capsys) -> None:
    pytest.importorskip("pandas")  # the [campaign] extra
    d = tmp_path / "c"
    assert sim_main(["campaign", "recovery", "--runs", "1", "--duration", "3", "--settle-by", "2", "--workers", "1",
                     "--out", str(d), "--no-progress"]) == 0
    path = tmp_path / "r0.mcap"
    assert sim_main(["replay", str(d), "--run", "0", "--no-figure", "--mcap", str(path)]) == 0
    assert f"wrote {path}" in capsys.readouterr().out
    summary, msgs = read_mcap(path)
    check_channels(summary, msgs)
    assert (len(msgs[TF]), len(msgs[SCENE]), len(msgs[PLOT])) == (151, 76, 151)
    log = np.genfromtxt(d / "replay-0" / "log.csv", delimiter=",", names=True)  # 100 Hz, 10 digits
    rows = {scene.sim_ns(tk): k for k, tk in enumerate(log["t_s"])}
    for ns, schema, data in msgs[TF]:
        p, _ = tf_pose(transforms(schema, data)["base_0"])
        k = rows[ns]
        assert np.allclose(p, [log["x_m"][k], log["y_m"][k], log["z_m"][k]], rtol=1e-9, atol=1e-9)
