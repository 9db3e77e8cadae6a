"""The launcher's defaults from the environment (sitl/launcher.py build_parser): what the container image
and the compose files set (docker/README.md), and a bad value refused by argparse with its name."""

from __future__ import annotations

import pytest

from sitl.launcher import build_parser

ENV = ("VEHICLE_ID", "SIM_SPEED", "SENSORS", "GCS_HOST", "API_HOST", "LOG_LEVEL", "VIEW_PORT", "VIEW_HOST")


@pytest.fixture
def env(monkeypatch: pytest.MonkeyPatch) -> pytest.MonkeyPatch:
    for k in ENV:
        monkeypatch.delenv(k, raising=False)
    return monkeypatch


@pytest.mark.usefixtures("env")  # the ENV variables unset
def test_without_the_environment_the_defaults_are_the_native_ones() -> None:
    a = build_parser().parse_args([])
    assert (a.vehicle_id, a.speed, a.sensors, a.gcs_host, a.api_host) == (0, 1.0, "indoor", "127.0.0.1", "127.0.0.1")
    assert a.view is None and a.view_host == "127.0.0.1"
    assert build_parser().parse_args(["--view"]).view == 8765


def test_the_image_s_environment_sets_the_defaults_and_the_command_line_wins(env: pytest.MonkeyPatch) -> None:
    for k, v in {"VEHICLE_ID": "2", "SIM_SPEED": "0.5", "SENSORS": "truth", "GCS_HOST": "host.docker.internal",
                 "VIEW_PORT": "8766", "VIEW_HOST": "0.0.0.0"}.items():
        env.setenv(k, v)
    a = build_parser().parse_args([])
    assert (a.vehicle_id, a.speed, a.sensors, a.gcs_host, a.api_host) == (2, 0.5, "truth", "host.docker.internal",
                                                                          "host.docker.internal")
    assert (a.view, a.view_host) == (8766, "0.0.0.0")
    b = build_parser().parse_args(["--view", "9000", "--view-host", "127.0.0.1", "--vehicle-id", "4"])
    assert (b.view, b.view_host, b.vehicle_id) == (9000, "127.0.0.1", 4)
    env.setenv("VIEW_PORT", "")  # set but empty (compose's ${VIEW_PORT:-}): no view
    assert build_parser().parse_args([]).view is None


def test_a_bad_value_in_the_environment_is_refused_by_name(env: pytest.MonkeyPatch,
                                                           capsys: pytest.CaptureFixture[str]) -> None:
    env.setenv("VIEW_PORT", "eighty")
    with pytest.raises(SystemExit) as exc:
        build_parser().parse_args([])
    assert exc.value.code == 2 and "--view" in capsys.readouterr().err


@pytest.mark.usefixtures("env")  # the ENV variables unset
def test_the_view_s_port_is_checked_before_anything_starts(capsys: pytest.CaptureFixture[str]) -> None:
    """A --view port that is not one, or that another process listens on, is a clear error at once (the
    view starts only after the vehicles are ready, and its failure then stopped them all)."""
    import socket

    from sitl.launcher import main
    from sitl.port_check import view_port_problem

    assert main(["--view", "70000"]) == 2 and "not a port" in capsys.readouterr().err
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        assert f"cannot listen on 127.0.0.1:{port}" in view_port_problem("127.0.0.1", port)
        assert main(["--view", str(port), "--vehicle-id", "197"]) == 2
        err = capsys.readouterr().err
        assert f"--view {port}: cannot listen" in err and "another live view" in err
    assert view_port_problem("127.0.0.1", port) == ""  # free again
