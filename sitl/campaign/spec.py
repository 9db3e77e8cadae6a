"""The campaigns: what each run draws from (seed, run), and what "recovered" means.

A run's inputs depend on the campaign's seed and the run's index only (numpy's SeedSequence of
the two), never on the number of runs, the engine or the worker: run k of seed S is the same
everywhere, so a table row can be replayed and a local pool and a cluster give the same rows.

- ``recovery`` (the paper's preset: Section V's vehicle and wind, no contact, no limits): a hover
  reference at x_d = (0, 0, 2) m, Q_d = I (the paper's reference at t = 0), and
  - the initial attitude uniform on SO(3) (a normalised 4-D Gaussian), except every tenth run
    (run % 10 == 9), which starts near-antipodal: a random axis and an angle uniform in
    [178, 180] deg from Q_d;
  - the initial position uniform in the 3 m ball around x_d, the body rates uniform in the
    2 rad/s ball; the VAs at rest along the base's e3 (Section V);
  - each of Section V's parameter errors (b_F, b_T, d, m_b, m_p, J_p) uniform within plus or
    minus the paper's value, independently;
  - the fresh-breeze wind with its own seed.
- ``gains``: the same draws, and each of the gains k_x, k_v, K_Q, K_omega and gamma scaled by a
  factor log-uniform in [1/2, 2] (one factor for each 3-vector).

Either flies a named gain set (autopilot.config.GainSet): the paper's printed gains, or the
``robust`` set of docs/campaigns.md.

- ``faults`` (the SITL preset: its actuator limits, ground contact, the indoor sensors through
  the estimator, the whole autopilot node with its flight manager and fault detection,
  sitl/managed_loop.py): a takeoff to 2 m, a hover, and at a time uniform in [0.5, 2] s after
  the takeoff one fault, uniform among
  - a VA jammed at a random angle (each joint angle off its hover angle by a uniform +-30 deg),
  - a rotor losing a share of its thrust uniform in [0.3, 1],
  - a gimbal rate limit uniform in [0.2, 2] rad/s,
  - a vision dropout (for good);
  the VA or rotor uniform among the three; the sensors' noise with the run's own seed.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from enum import StrEnum

import numpy as np

from autopilot.config import GainSet
from tricopter_common.params import ParameterError, _set, _Validated, check_int, check_positive, paper_model_errors


class Campaign(StrEnum):
    RECOVERY = "recovery"
    GAINS = "gains"
    FAULTS = "faults"


X_REF_M = (0.0, 0.0, 2.0)  # the hover reference's position; its attitude is the identity
NEAR_ANTIPODAL_EVERY = 10  # run % 10 == 9 starts near-antipodal: 10 % of the runs
NEAR_ANTIPODAL_MIN_DEG = 178.0
POS_BALL_M = 3.0
RATE_BALL_RAD_S = 2.0
ERROR_NAMES = ("b_F", "b_T", "d", "m_b", "m_p", "J_p")  # Section V's errors, drawn within +-its value
GAIN_NAMES = ("k_x", "k_v", "K_Q", "K_omega", "gamma")
GAIN_RANGE = (0.5, 2.0)


@dataclass(frozen=True, eq=False)
class Criteria(_Validated):
    """Recovered: by settle_by_s, ||e_x|| < pos_tol_m and Psi < psi_tol, both staying below to
    the end of the run (duration_s), and never diverged (a state that is not finite, or
    ||e_x|| > diverge_pos_m)."""

    duration_s: float = 10.0
    settle_by_s: float = 5.0
    pos_tol_m: float = 0.05
    psi_tol: float = 1e-3
    diverge_pos_m: float = 100.0

    def __post_init__(self) -> None:
        for f in fields(self):
            _set(self, f.name, check_positive(f"Criteria.{f.name}", getattr(self, f.name)))
        if self.settle_by_s >= self.duration_s:
            raise ParameterError(f"Criteria.settle_by_s: {self.settle_by_s:g} s must be before the end of the run, "
                                 f"duration_s = {self.duration_s:g} s")
        if self.psi_tol >= 2.0:
            raise ParameterError(f"Criteria.psi_tol: {self.psi_tol:g} must be below 2, Psi's largest value")


@dataclass(frozen=True)
class RunInputs:
    """Everything a run depends on (its row's input columns)."""

    campaign: Campaign
    seed: int
    run: int
    near_antipodal: bool
    q0: tuple[float, float, float, float]  # base -> world, w x y z
    x0_m: tuple[float, float, float]
    omega0_b: tuple[float, float, float]
    errors: tuple[float, ...]  # in ERROR_NAMES order: relative errors of the autopilot's model
    wind_seed: int
    gain_scale: tuple[float, ...]  # in GAIN_NAMES order, on the gain set's values
    gains: GainSet = GainSet.PAPER

    @property
    def angle0_deg(self) -> float:
        """The initial attitude's rotation angle from the reference (Q_d = I)."""
        return math.degrees(2.0 * math.acos(min(1.0, abs(self.q0[0]))))

    def columns(self) -> dict[str, object]:
        c: dict[str, object] = {"campaign": self.campaign.value, "seed": self.seed, "run": self.run,
                                "near_antipodal": self.near_antipodal}
        c.update({f"q0_{a}": v for a, v in zip("wxyz", self.q0, strict=True)})
        c["angle0_deg"] = self.angle0_deg
        c.update({f"x0_{a}_m": v for a, v in zip("xyz", self.x0_m, strict=True)})
        c["pos_err0_m"] = float(np.linalg.norm(np.subtract(self.x0_m, X_REF_M)))
        c.update({f"omega0_{a}_rad_s": v for a, v in zip("xyz", self.omega0_b, strict=True)})
        c["omega0_rad_s"] = float(np.linalg.norm(self.omega0_b))
        c.update({f"err_{n}": v for n, v in zip(ERROR_NAMES, self.errors, strict=True)})
        c["wind_seed"] = self.wind_seed
        c["gains"] = self.gains.value
        c.update({f"gain_{n}": v for n, v in zip(GAIN_NAMES, self.gain_scale, strict=True)})
        return c


class FaultCase(StrEnum):
    VA_JAM = "va_jam"
    ROTOR_LOSS = "rotor_loss"
    GIMBAL_RATE_LIMIT = "gimbal_rate_limit"
    VISION_DROPOUT = "vision_dropout"


JAM_OFFSET_DEG = 30.0
LOSS_RANGE = (0.3, 1.0)
RATE_LIMIT_RANGE_RAD_S = (0.2, 2.0)
FAULT_AFTER_S = (0.5, 2.0)  # after the takeoff is complete


@dataclass(frozen=True)
class FaultInputs:
    """A faults run's inputs (its row's input columns)."""

    campaign: Campaign
    seed: int
    run: int
    case: FaultCase
    instance: int  # the VA or rotor, 0-2
    value: float  # the thrust share lost, the rate limit [rad/s], or NaN
    jam_offset_rad: tuple[float, float]  # VA_JAM: the joint angles' offsets from the hover's
    after_s: float  # the fault's time after the takeoff completes
    sensor_seed: int
    gains: GainSet = GainSet.PAPER

    def columns(self) -> dict[str, object]:
        return {"campaign": self.campaign.value, "seed": self.seed, "run": self.run, "gains": self.gains.value,
                "fault": self.case.value, "instance": self.instance, "value": self.value,
                "jam_offset1_deg": math.degrees(self.jam_offset_rad[0]),
                "jam_offset2_deg": math.degrees(self.jam_offset_rad[1]), "fault_after_s": self.after_s,
                "sensor_seed": self.sensor_seed}


def draw_fault(seed: int, run: int, gains: GainSet = GainSet.PAPER) -> FaultInputs:
    """Run `run` of the faults campaign with seed `seed` (see the module docstring)."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, run, 14]))
    case = list(FaultCase)[int(rng.integers(0, len(FaultCase)))]
    instance = int(rng.integers(0, 3))
    loss = float(rng.uniform(*LOSS_RANGE))
    limit = float(rng.uniform(*RATE_LIMIT_RANGE_RAD_S))
    off = tuple(float(v) for v in np.radians(rng.uniform(-JAM_OFFSET_DEG, JAM_OFFSET_DEG, 2)))
    value = {FaultCase.ROTOR_LOSS: loss, FaultCase.GIMBAL_RATE_LIMIT: limit}.get(case, math.nan)
    return FaultInputs(campaign=Campaign.FAULTS, seed=seed, run=run, case=case, instance=instance, value=value,
                       jam_offset_rad=off if case == FaultCase.VA_JAM else (0.0, 0.0),
                       after_s=float(rng.uniform(*FAULT_AFTER_S)), sensor_seed=int(rng.integers(0, 2**31 - 1)),
                       gains=GainSet(gains))


def _unit(rng: np.random.Generator, n: int) -> np.ndarray:
    while True:  # a zero-norm draw has probability 0; the loop ends at once in practice
        v = rng.standard_normal(n)
        r = float(np.linalg.norm(v))
        if r > 1e-12:
            return v / r


def _in_ball(rng: np.random.Generator, radius: float) -> np.ndarray:
    return _unit(rng, 3) * radius * float(rng.random()) ** (1.0 / 3.0)


def draw(campaign: Campaign, seed: int, run: int, gains: GainSet = GainSet.PAPER) -> RunInputs | FaultInputs:
    """Run `run` of campaign `campaign` with seed `seed` (see the module docstring), flown with the
    gain set `gains` (scaled, in the gains campaign)."""
    campaign, gains = Campaign(campaign), GainSet(gains)
    check_int("seed", seed, lo=0)
    check_int("run", run, lo=0)
    if campaign is Campaign.FAULTS:
        return draw_fault(seed, run, gains)
    rng = np.random.default_rng(np.random.SeedSequence([seed, run]))
    near = run % NEAR_ANTIPODAL_EVERY == NEAR_ANTIPODAL_EVERY - 1
    if near:
        axis = _unit(rng, 3)
        angle = math.radians(rng.uniform(NEAR_ANTIPODAL_MIN_DEG, 180.0))
        q = np.concatenate(([math.cos(angle / 2)], math.sin(angle / 2) * axis))
    else:
        q = _unit(rng, 4)
        q = q if q[0] >= 0.0 else -q
    x0 = np.add(X_REF_M, _in_ball(rng, POS_BALL_M))
    w0 = _in_ball(rng, RATE_BALL_RAD_S)
    bounds = asdict(paper_model_errors())
    errors = tuple(float(rng.uniform(-abs(bounds[n]), abs(bounds[n]))) for n in ERROR_NAMES)
    wind_seed = int(rng.integers(0, 2**31 - 1))
    if campaign is Campaign.GAINS:
        lo, hi = math.log(GAIN_RANGE[0]), math.log(GAIN_RANGE[1])
        scale = tuple(float(math.exp(rng.uniform(lo, hi))) for _ in GAIN_NAMES)
    else:
        scale = (1.0,) * len(GAIN_NAMES)
    return RunInputs(campaign=campaign, seed=seed, run=run, near_antipodal=near,
                     q0=tuple(float(v) for v in q), x0_m=tuple(float(v) for v in x0),
                     omega0_b=tuple(float(v) for v in w0), errors=errors, wind_seed=wind_seed, gain_scale=scale,
                     gains=gains)


def check_runs(runs: int) -> int:
    return check_int("--runs", runs, lo=1, hi=10_000_000)


def check_seed(seed: int) -> int:
    return check_int("--seed", seed, lo=0, hi=2**63 - 1)
