"""Benchmark: what flying on sensors costs (issue 12).

Prints, measured in one run:
- the estimator's cost per IMU sample (``Estimator.update``: propagation, the VA states, and the
  vision fusion with its re-propagation every 10th sample), and the sensor models' per period,
  median over a hover;
- the lockstep real-time factor of one vehicle across the processes (plant and autopilot,
  --speed 0, on the ground), with --sensors truth and --sensors indoor, alternated --repeat
  times, and their ratio. Goal (issue 12): the estimator costs at most 15 % of the lockstep rate.
"""

from __future__ import annotations

import argparse
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
VID = 46  # its Zenoh port 7496


def per_sample(n: int) -> tuple[float, float]:
    """Median wall time [us] of one Estimator.update and of one SensorModels.read in a hover."""
    sys.path.insert(0, str(ROOT))
    import numpy as np

    from autopilot.config import paper_controller_model
    from autopilot.controller import TricopterController
    from autopilot.estimator import Estimator
    from autopilot.trajectories import HoverPose
    from plant.fleet import PlantSim
    from plant.sensor_models import SensorModels
    from plant.state import make_state
    from tricopter_common.params import paper_plant
    from tricopter_common.sensor_params import SensorSuite

    TricopterController.warm_up()
    cfg, model, suite = paper_plant(), paper_controller_model(), SensorSuite()
    sim = PlantSim(cfg, make_state(x=(0.0, 0.0, 2.0)), 1000.0)
    ctl = TricopterController(model)
    sens = SensorModels(suite, 1000.0, cfg.vehicle.g)
    est = Estimator(suite, 1000.0, model.g, model.J_p)
    ref = HoverPose().sample(np.zeros(1))[0]
    u = np.zeros(9)
    t_est, t_sens = [], []
    for k in range(n):
        a = time.perf_counter()
        rd = sens.read(sim.y, k)
        b = time.perf_counter()
        y_hat = est.update(rd, k, u)
        c = time.perf_counter()
        t_sens.append(b - a)
        t_est.append(c - b)
        u = np.zeros(9) if y_hat is None else ctl.update(y_hat.copy(), ref).copy()
        sim.step(u)
    return statistics.median(t_est[1000:]) * 1e6, statistics.median(t_sens[1000:]) * 1e6


def lockstep_rtf(sensors: str, seconds: float) -> float:
    """Simulated s per wall s of plant + autopilot in lockstep for ``seconds`` of simulated time."""
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    with tempfile.TemporaryDirectory() as d:
        ids = ["--vehicle-id", str(VID), "--sensors", sensors]
        ap = subprocess.Popen([sys.executable, "-m", "autopilot.process", *ids], env=env, start_new_session=True,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            log = Path(d) / "plant.log"
            with open(log, "w") as fh:
                subprocess.run([sys.executable, "-m", "plant.process", *ids, "--duration", str(seconds),
                                "--wait-peer", "0"], env=env, stdout=fh, stderr=subprocess.STDOUT, timeout=600,
                               check=True)
            m = re.search(r"\(([0-9.]+)x real time\)", log.read_text())
            if m is None:
                raise RuntimeError(f"no real-time factor in the plant's log:\n{log.read_text()[-2000:]}")
            return float(m.group(1))
        finally:
            ap.terminate()
            ap.wait(15)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--samples", type=int, default=20000)
    p.add_argument("--seconds", type=float, default=20.0, help="simulated seconds per lockstep run")
    p.add_argument("--repeat", type=int, default=2)
    args = p.parse_args()
    t_est, t_sens = per_sample(args.samples)
    print(f"per sample (hover, median): estimator {t_est:.1f} us, sensor models {t_sens:.1f} us")
    rtf: dict[str, list[float]] = {"truth": [], "indoor": []}
    for _ in range(args.repeat):
        for s in rtf:
            rtf[s].append(lockstep_rtf(s, args.seconds))
    for s, v in rtf.items():
        print(f"lockstep across the processes, --sensors {s}: {statistics.median(v):.2f}x real time "
              f"({', '.join(f'{x:.2f}' for x in v)})")
    r = statistics.median(rtf["indoor"]) / statistics.median(rtf["truth"])
    print(f"ratio indoor / truth: {r:.2f} (the estimator and sensors cost {100 * (1 - r):.0f} % of the lockstep rate; "
          f"goal <= 15 %)")


if __name__ == "__main__":
    main()
