"""Start and stop the real SITL processes for tests: own process groups, always killed."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from tricopter_common.lifetime import child_env

ROOT = Path(__file__).resolve().parents[1]


class Proc:
    def __init__(self, name: str, module: str, args: list[str], log_dir: Path) -> None:
        self.name = name
        self.log_path = log_dir / f"{name}.log"
        env = child_env(dict(os.environ, PYTHONPATH=str(ROOT)))  # ends with pytest, even if pytest aborts
        with open(self.log_path, "ab") as out:  # the child has its own copy of the descriptor
            self.p = subprocess.Popen([sys.executable, "-m", module, *args], stdin=subprocess.DEVNULL,
                                      stdout=out, stderr=subprocess.STDOUT,
                                      start_new_session=True, env=env, cwd=str(ROOT))

    @property
    def pid(self) -> int:
        return self.p.pid

    def alive(self) -> bool:
        return self.p.poll() is None

    def log(self) -> str:
        return self.log_path.read_text(errors="replace")

    def kill(self, sig: int = signal.SIGKILL) -> None:
        if self.alive():
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.p.pid, sig)

    def stop(self, timeout: float = 10.0) -> int | None:
        """SIGTERM the group, wait, SIGKILL what is left; returns the exit code."""
        self.kill(signal.SIGTERM)
        with contextlib.suppress(subprocess.TimeoutExpired):
            self.p.wait(timeout=timeout)
        with contextlib.suppress(ProcessLookupError):
            os.killpg(self.p.pid, signal.SIGKILL)
        self.p.wait(timeout=10)
        return self.p.returncode


class Vehicle:
    """Plant + autopilot of one vehicle id (Zenoh port 7450 + id)."""

    def __init__(self, vid: int, log_dir: Path, plant_args: list[str] = (), ap_args: list[str] = ()) -> None:
        self.vid = vid
        self.log_dir = log_dir
        self.plant_args = ["--vehicle-id", str(vid), *plant_args]
        self.ap_args = ["--vehicle-id", str(vid), *ap_args]
        self.ap = Proc(f"autopilot-{vid}", "autopilot.process", self.ap_args, log_dir)
        self.plant = Proc(f"plant-{vid}", "plant.process", self.plant_args, log_dir)

    def restart_autopilot(self) -> None:
        self.ap.stop()
        self.ap = Proc(f"autopilot-{self.vid}", "autopilot.process", self.ap_args, self.log_dir)

    def restart_plant(self) -> None:
        self.plant.stop()
        self.plant = Proc(f"plant-{self.vid}", "plant.process", self.plant_args, self.log_dir)

    def stop(self) -> None:
        for p in (self.plant, self.ap):
            p.stop()

    def logs(self) -> str:
        return "\n".join(f"--- {p.name}\n{p.log()[-4000:]}" for p in (self.plant, self.ap))


def wait(pred, timeout: float, poll: float = 0.05) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(poll)
    return False
