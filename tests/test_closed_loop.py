"""The closed loop in one process: holonomic hover at arbitrary attitudes, with model errors."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from autopilot.config import paper_controller_model
from autopilot.controller import TricopterController
from autopilot.trajectories import HoverPose
from plant.state import make_state
from sitl.scenario import run_closed_loop
from tricopter_common import so3
from tricopter_common.params import paper_plant

ATTITUDES = {
    "level": np.eye(3),
    "rolled_90": so3.rot_x(math.pi / 2),
    "pitched_90": so3.rot_y(math.pi / 2),
    "upside_down": so3.rot_x(math.pi),
    "random": Rotation.from_rotvec([0.9, -1.7, 0.4]).as_matrix(),
}


def _hover(R_d, wind: bool, duration_s: float = 6.0, start_R=None):
    plant = paper_plant(wind=wind)
    ctl = TricopterController(paper_controller_model())
    # start 0.3 m off and 30 deg from the target (a step, not a smooth reference)
    R0 = R_d @ so3.rot_z(math.radians(30)) if start_R is None else start_R
    y0 = make_state(x=(0.3, -0.2, 1.8), R_wb=R0)
    ref = HoverPose(x=(0.0, 0.0, 2.0), R_wb=tuple(map(tuple, R_d)))
    res, timing = run_closed_loop(plant, ctl, ref, y0, duration_s)
    assert timing["diverged_at_s"] is None
    return res


@pytest.mark.parametrize("name", sorted(ATTITUDES))
def test_holds_position_and_any_attitude_in_calm_air(name):
    res = _hover(ATTITUDES[name], wind=False)
    late = res.t >= 4.0
    assert np.max(res.series["pos_err_m"][late]) < 2e-3
    assert np.max(res.series["psi"][late]) < 1e-5


def test_holds_rolled_90_in_the_fresh_breeze():
    res = _hover(ATTITUDES["rolled_90"], wind=True, duration_s=8.0)
    late = res.t >= 4.0
    assert np.max(res.series["pos_err_m"][late]) < 0.02
    assert np.max(res.series["psi"][late]) < 1e-4
    # attitude and position are independent: the thrusts point sideways in the body
    fd = res.aux[late][:, 0:9].reshape(-1, 3, 3)
    assert np.all(np.abs(fd[:, :, 2]) < 0.5 * np.linalg.norm(fd, axis=2))


def test_model_errors_matter_position_offset_without_them_is_smaller():
    plant = paper_plant(wind=False)
    y0 = make_state(x=(0.0, 0.0, 2.0))
    ref = HoverPose(x=(0.0, 0.0, 2.0))
    errs = []
    for model in (paper_controller_model(), plant.vehicle):
        res, _ = run_closed_loop(plant, TricopterController(model), ref, y0, 5.0)
        errs.append(np.max(res.series["pos_err_m"][res.t >= 3.0]))
    assert errs[1] < 0.2 * errs[0]
    assert errs[1] < 1e-4
