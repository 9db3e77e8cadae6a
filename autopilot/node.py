"""One vehicle's autopilot between its messages and its pure core (:class:`autopilot.core.Autopilot`).

It decodes what arrives (commands, setpoints, mission items, the bridge's link status), computes
the command answering each of its states (:mod:`autopilot.fleet` brings the fleet's states and
sends the fleet's commands), runs commands once each (a resend is answered from the reply cache),
holds back what cannot run yet, and publishes the status and the parameters. The publishers and
the wall clock are injected; :mod:`autopilot.process` wires them to Zenoh.

Flying on sensors, it runs the vehicle's estimator on every period's readings (:meth:`estimate`),
publishes the estimate and the estimator's status (EST_STATUS) with the telemetry's decimation,
hands external vision from MAVLink (EXT_VISION) to the estimator as EKF_EV_SRC says, and gives
the core the age of the last fused aiding sample for the estimator failsafe.

Held-back commands:
- a MISSION_SET whose items are still on their way (Zenoh orders messages per key, not across
  keys): retried for up to MISSION_ITEMS_WAIT_S;
- a flight command before the flight kernels are loaded (a first start compiles them while the
  ground kernels already serve): answered IN_PROGRESS, with the load's progress, every
  PROGRESS_EVERY_S until the kernels are in, then run and answered; FAILED if they cannot load.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import cast

import numpy as np
from numpy.typing import NDArray

from autopilot.battery import BatteryReading
from autopilot.calibration import board_rotation, gyro_offsets
from autopilot.controller import AUX_SIZE
from autopilot.core import Autopilot
from autopilot.estimator import (
    C_FUSED,
    C_IN_A_ROW,
    C_LAST_CHI2,
    C_REJECTED,
    C_RES_ATT,
    C_RES_POS,
    C_RESETS,
    E_P,
    E_TH,
    E_V,
    GATE_CHI2,
    Estimator,
)
from autopilot.failsafe import Failsafe
from autopilot.lists import KIND_OF_COMMIT, ListFile, ListFileError, lists_of, records, restore
from autopilot.mission import item_from_record
from autopilot.params import SPECS, EvSrc
from tricopter_common import messages as msg
from tricopter_common import topics
from tricopter_common.faults import FaultKind
from tricopter_common.layout import READING, REF, REF_SIZE
from tricopter_common.messages import Command, EstFlags, Kernels, Result, Severity
from tricopter_common.runtime import Recorder

MISSION_ITEMS_WAIT_S = 0.5
PROGRESS_EVERY_S = 1.0
FLIGHT_WAIT_S = 600.0  # a flight command waits this long for the flight kernels, then FAILED
STATUS_EVERY_S = 0.1  # wall clock, while states come; 0.5 s without them
REPLY_CACHE = 64
WARN_IN_A_ROW = 5  # vision samples rejected in a row before the autopilot warns
LOOP_RING = 1000  # state-to-command latencies kept for the status percentiles
# commands that plan a reference or fly: they need the flight kernels (autopilot/kernels.py)
NEEDS_FLIGHT = frozenset({Command.TAKEOFF, Command.LAND, Command.RETURN, Command.REPOSITION, Command.SET_MODE,
                          Command.MISSION_START})
SPEC_INDEX = {s.name: i for i, s in enumerate(SPECS)}


@dataclass
class Outputs:
    """Where the node's messages go (Zenoh publishers' put, or a test's list.append)."""

    status: Callable[[bytes], None]
    reply: Callable[[bytes], None]
    param: Callable[[bytes], None]
    estimate: Callable[[bytes], None] | None = None  # flying on sensors: the state estimate, 50 Hz
    est_status: Callable[[bytes], None] | None = None  # flying on sensors: the estimator's status, with it
    fault: Callable[[bytes], None] | None = None  # accepted failure injections, to the plant (topics.FAULT)
    lists: Callable[[bytes], None] | None = None  # the lists in force, to the bridge (topics.LISTS)
    view: Callable[[bytes], None] | None = None  # the reference and the VA references, 50 Hz (topics.VIEW)


@dataclass
class KernelState:
    """How far the kernels are: the Kernels flags loaded, and the load in progress (done of total)."""

    loaded: Kernels = Kernels(0)  # HOLD, FLIGHT
    done: int = 0
    total: int = 0
    compiling: bool = False
    failed: str = ""


@dataclass
class Held:
    first_wall: float
    payload: bytes
    first_t: float = math.nan  # the simulated time it arrived
    last_progress: float = -math.inf


class AutopilotNode:
    def __init__(self, vid: int, ap: Autopilot, out: Outputs, wall: Callable[[], float],
                 log: logging.Logger | logging.LoggerAdapter,
                 record: bool = False, kernels: KernelState | None = None, lists_file: ListFile | None = None) -> None:
        self.vid = vid
        self.lists_file = lists_file or ListFile(None)  # where the lists persist (none: nowhere)
        self.ap = ap
        self.out = out
        self.wall = wall
        self.log = log
        self.kernels = KernelState() if kernels is None else kernels  # a fleet's nodes share theirs
        self.drops = msg.DropCounter(log)
        self._sticks_logged = -math.inf  # wall time an ignored stick source was last logged
        self.fleet_drops: msg.DropCounter | None = None  # the fleet exchange's (messages of every vehicle)
        self.replied: dict[int, bytes] = {}  # recent request ids -> their reply, for resent commands
        self.held: dict[int, Held] = {}  # request id -> a command waiting (items, or flight kernels)
        self.loop_us = np.zeros(LOOP_RING)  # ring buffer of the last state-to-command latencies [us]
        self.n_loop = 0
        self.rec = Recorder(t=(), u=(9,), aux=(AUX_SIZE,)) if record else None  # --record
        self.last_state_wall: float | None = None
        self.last_seq = -1
        self.last_status_wall = -math.inf
        self.events_sent = 0
        self.reached_sent = 0
        self._sim_bat_sent: tuple[float, float] | None = None  # SIM_BAT_* as last sent to the plant
        self._sim_bat_version = -1  # the parameters' version they were compared at
        self._t_state, self._u_state = 0.0, np.zeros(9)  # the last state's time and command (after_state)
        self._t_ns_state = 0
        self.estimator: Estimator | None = None  # flying on sensors: an autopilot.estimator.Estimator (on_readings)
        self._u_applied = np.zeros(9)  # the command of the last period, which the estimator takes
        self._enc_est = msg.FastEncoder(msg.Kind.STATE, vid)  # plant_mode 0, wind 0: an estimate
        self._y_hat: NDArray[np.float64] | None = None
        self._rejected_logged = -math.inf
        self._enc_est_status = msg.FastEncoder(msg.Kind.EST_STATUS, vid)
        self._est_floats = np.zeros(self._enc_est_status.floats.size)  # its leading floats, gyro_b to baro_h_m
        self._imu = np.zeros(6)  # the last period's raw gyro [rad/s] and accelerometer [m/s^2] sample, the board's FLU
        self._imu_body = np.zeros(6)  # and corrected (the estimator's, HIGHRES_IMU's): body FLU
        # outdoors: the last GNSS fix (pos 3, vel 3, epoch, the receiver's sigmas), field (3), height
        self._outdoor = np.zeros(13)
        self._outdoor_flags = EstFlags(0)
        self._r_est: NDArray[np.float64] | None = None  # the estimator's readings when they differ from the plant's
        # the calibrations' corrections of the IMU, read again on a change: the gyro offsets (CAL_GYRO0_*)
        # taken off, then the board's rotation (SENS_BOARD_*_OFF) back to the body, as PX4's sensors module
        self._gyro_off, self._board_R, self._gyro_off_version = np.zeros(3), np.eye(3), -1
        self._gyro_calibrated = False  # any correction to make
        # the estimator failsafe's input: when (simulated s) an aiding sample was last fused, or the
        # filter (re)started; the fused and reset counts it was seen at
        self._t_aided: float | None = None
        self._fused_seen = self._resets_seen = -1.0
        self._ev_src, self._ev_src_version = EvSrc.SIMULATED, -1  # ev_source()'s cache
        self.ev_ignored = 0  # EXT_VISION messages not used (EKF_EV_SRC 0, or flying on the truth)
        self._ev_ignored_logged = -math.inf

    def ev_source(self) -> EvSrc:
        """EKF_EV_SRC, read again only when a parameter has changed (it is asked every period)."""
        params = self.ap.params
        if self._ev_src_version != params.version:
            self._ev_src, self._ev_src_version = EvSrc(int(params["EKF_EV_SRC"])), params.version
        return self._ev_src

    def estimate(self, seq: int, r: NDArray[np.float64]) -> bool:
        """Flying on sensors: period ``seq``'s readings ``r`` (checked finite) into the estimator,
        every period's, also those not answered (each carries an IMU sample). Whether there is an
        estimate (none before the first vision sample)."""
        est = self.estimator
        # the raw sample: the land detector's at-rest test and a calibration's input (the same array, in place)
        self._imu[0:3] = r[READING.GYRO]
        self._imu[3:6] = r[READING.ACCEL]
        self.ap.imu_b = self._imu
        imu = self._imu_corrected()
        no_sim_vision = self.ev_source() == EvSrc.MAVLINK  # MAVLink only: the simulated vision must not reach it
        if no_sim_vision or self._gyro_calibrated:
            if self._r_est is None or self._r_est.shape != r.shape:
                self._r_est = np.empty_like(r)
            np.copyto(self._r_est, r)  # a copy: r is the fleet decoder's buffer
            r = self._r_est
            if no_sim_vision:
                r[READING.VIS_NEW] = 0.0
            r[READING.GYRO] = imu[0:3]  # the calibrated samples, as PX4's sensors module gives its EKF
            r[READING.ACCEL] = imu[3:6]
        if r[READING.GNSS_NEW] or r[READING.MAG_NEW] or r[READING.BARO_NEW]:
            self._outdoor_reading(r)
        assert est is not None  # estimate() is called only flying on sensors, with an estimator
        rejected = est.rejected
        self._y_hat = est.update(r, seq, self._u_applied)
        self.ap.fm.height_sigma_m = math.sqrt(max(float(est.P[2, 2]), 0.0))  # the pre-arm ground check's tolerance
        self._aiding_age(seq * est.E.dt)
        # single rejections are the gate's expected false alarms (1 in 1000 at p = 0.999, one per
        # 10 s of 100 Hz vision): only a run of them is worth a warning
        if est.rejected != rejected and est.cnt[C_IN_A_ROW] >= WARN_IN_A_ROW and \
                self.wall() - self._rejected_logged > 1.0:
            self._rejected_logged = self.wall()
            self.log.warning("t=%.3f s: vision rejected by the gate %d times in a row (chi2 %.1f, innovation "
                             "%.1f mm, %.2f deg; %d rejected, %d fused, %d resets so far)", seq * est.E.dt,
                             int(est.cnt[C_IN_A_ROW]), est.cnt[C_LAST_CHI2], est.cnt[C_RES_POS] * 1e3,
                             math.degrees(est.cnt[C_RES_ATT]), est.rejected, est.fused, est.resets)
        if self._y_hat is None:
            self._u_applied[:] = 0.0  # no command goes out: the plant stops the rotors
        return self._y_hat is not None

    def _imu_corrected(self) -> NDArray[np.float64]:
        """This period's IMU sample corrected, body FLU: gyro R (w - CAL_GYRO0_*), accelerometer R f, R the
        board's rotation (SENS_BOARD_*_OFF). A change (a calibration just done) moves the estimator's
        biases by as much (Estimator.remap_imu), so its estimate does not jump: the gyro bias it had
        found is now the offsets' part, the accelerometer's the board's tilt."""
        params = self.ap.params
        if self._gyro_off_version != params.version:
            off, R = gyro_offsets(params), board_rotation(params)
            changed = not (np.array_equal(off, self._gyro_off) and np.array_equal(R, self._board_R))
            if self.estimator is not None and self._gyro_off_version >= 0 and changed:  # not the first read
                D = R @ self._board_R.T
                self.estimator.remap_imu(D, R @ (self._gyro_off - off), self._board_R @ self._imu[3:6])
            self._gyro_off_version, self._gyro_off, self._board_R = params.version, off, R
            self._gyro_calibrated = bool(off.any()) or not np.array_equal(R, np.eye(3))
        b = self._imu_body
        if self._gyro_calibrated:
            np.dot(self._board_R, self._imu[0:3] - self._gyro_off, out=b[0:3])
            np.dot(self._board_R, self._imu[3:6], out=b[3:6])
        else:
            b[:] = self._imu
        return b

    def _aiding_age(self, t: float) -> None:
        """The estimator failsafe's input at simulated time t: the age of the last fused aiding sample.
        A reset to vision (after RESET_AFTER rejections in a row) restarts the filter on a sample, as
        its initialisation does: fresh too. None (no failsafe) while there is no estimate."""
        if self._y_hat is None:
            self.ap.aid_age_s = None
            return
        assert self.estimator is not None  # an estimate comes from the estimator
        cnt = self.estimator.cnt
        fused, resets = float(cnt[C_FUSED]), float(cnt[C_RESETS])
        if self._t_aided is None or fused != self._fused_seen or resets != self._resets_seen:
            self._t_aided = t
            self._fused_seen, self._resets_seen = fused, resets
        self.ap.aid_age_s = t - self._t_aided

    def _outdoor_reading(self, r: NDArray[np.float64]) -> None:
        """The outdoor sensors' last readings, for EST_STATUS (GPS_RAW_INT, HIGHRES_IMU)."""
        o = self._outdoor
        if r[READING.GNSS_NEW]:
            o[0:3], o[3:6], o[6] = r[READING.GNSS_X], r[READING.GNSS_V], r[READING.GNSS_T]
            assert self.estimator is not None  # outdoor readings go to the estimator (estimate())
            gn = self.estimator.suite.gnss
            o[7], o[8] = gn.sigma_h_m, gn.sigma_v_m
            self._outdoor_flags |= EstFlags.GNSS | (EstFlags.RTK if gn.sigma_h_m < 0.1 else EstFlags(0))
        if r[READING.MAG_NEW]:
            o[9:12] = r[READING.MAG]
            self._outdoor_flags |= EstFlags.MAG
        if r[READING.BARO_NEW]:
            o[12] = r[READING.BARO_H]
            self._outdoor_flags |= EstFlags.BARO

    def est_status(self) -> bytes | None:
        """The EST_STATUS of the last period (None without an estimate, or if something is not finite)."""
        est = self.estimator
        if est is None or self._y_hat is None or self.ap.aid_age_s is None:
            return None
        cnt, d = est.cnt, np.diagonal(est.P)  # P may hold more than the 18 base states: only the E_* blocks
        f = self._est_floats
        f[0:6] = self._imu_body  # HIGHRES_IMU and the ULog's sensor_combined are the calibrated samples, as PX4's
        f[6:9] = d[E_P:E_P + 3]
        f[9:12] = d[E_V:E_V + 3]
        f[12:15] = d[E_TH:E_TH + 3]
        np.sqrt(np.maximum(f[6:15], 0.0), out=f[6:15])
        f[15] = cnt[C_LAST_CHI2]
        f[16] = cnt[C_LAST_CHI2] / GATE_CHI2
        f[17] = self.ap.aid_age_s
        f[18:31] = self._outdoor
        if not np.isfinite(f).all():
            return None
        src = self.ev_source()
        flags = EstFlags.INITIALISED | self._outdoor_flags
        if self.ap.aid_age_s <= self.ap.params["COM_EKF_TO"]:
            flags |= EstFlags.AIDED
        if cnt[C_IN_A_ROW] > 0:
            flags |= EstFlags.REJECTING
        if src in (EvSrc.SIMULATED, EvSrc.BOTH):
            flags |= EstFlags.SIM_VISION
        if src in (EvSrc.MAVLINK, EvSrc.BOTH):
            flags |= EstFlags.MAVLINK_VISION
        enc = self._enc_est_status
        for name, c in (("fused", C_FUSED), ("rejected", C_REJECTED), ("in_a_row", C_IN_A_ROW), ("resets", C_RESETS)):
            enc.set(name, min(int(cnt[c]), 0xFFFFFFFF))
        enc.set("flags", int(flags))
        return enc.pack(self.last_seq, self._t_ns_state, f)
    def on_readings(self, t_rx: float, seq: int, t_ns: int) -> NDArray[np.float64] | None:
        """The torques answering the last readings given to :meth:`estimate` (period ``seq``),
        computed on the estimate; None if there is none yet."""
        if self._y_hat is None:
            return None
        u = self.on_state(t_rx, seq, t_ns, self._y_hat)
        self._u_applied[:] = u
        return u

    # --- states ------------------------------------------------------------------------------------
    def on_state(self, t_rx: float, seq: int, t_ns: int, y: NDArray[np.float64]) -> NDArray[np.float64]:
        """The actuator torques (9,) answering plant state ``seq`` (``y``: a checked-finite state,
        received at wall time ``t_rx``). Call :meth:`after_state` once they are sent."""
        ap = self.ap
        now = self.wall()
        active = ap.failsafes.active
        if seq < self.last_seq or (active and Failsafe.STATE_LOSS in active):
            # the plant came back (or restarted): start afresh from what it says now
            self.log.info("plant state back at t=%.3f s (seq %d)", t_ns * 1e-9, seq)
            ap.ctl.reset()
        self.last_state_wall = now
        self.last_seq = seq
        if active:  # a fresh state (age 0) can only clear a failsafe: with none active it changes nothing
            ap.state_age(0.0)
        t = t_ns * 1e-9
        u = ap.on_state(t, np.array(y))  # a copy of its own: the core keeps it as the latest state
        self.loop_us[self.n_loop % LOOP_RING] = (self.wall() - t_rx) * 1e6
        self.n_loop += 1
        self._t_state, self._u_state, self._t_ns_state = t, u, t_ns
        return u

    def after_state(self) -> None:
        """After the command answering a state is sent, off the round trip: its --record row and
        the status, when one is due (periodic, an event, a mission item reached)."""
        if self.rec is not None:
            self.rec.append(self._t_state, self._u_state, self.ap.ctl.aux)  # the controller's buffers: until the next
        if self.out.estimate is not None and self._y_hat is not None and \
                self.last_seq % topics.TELEMETRY_DECIMATION == 0:
            self.out.estimate(self._enc_est.pack(self.last_seq, self._t_ns_state, self._y_hat, self._u_state))
            st = self.est_status() if self.out.est_status is not None else None
            if st is not None:
                assert self.out.est_status is not None  # st is computed only when there is one
                self.out.est_status(st)
        if self.out.view is not None and self.last_seq % topics.TELEMETRY_DECIMATION == 0:
            self.out.view(self._view())
        for name in dict.fromkeys(self.ap.params.take_changed()):  # set by the autopilot itself (a calibration)
            self.publish_param(name, 0)
        if self.ap.params.version != self._sim_bat_version:
            self._sim_bat_version = self.ap.params.version
            self.sim_battery()
        fm = self.ap.fm
        if self.wall() - self.last_status_wall > STATUS_EVERY_S or fm.n_events != self.events_sent or \
                fm.mission.reached_n != self.reached_sent:  # every item reached, as it happens
            self.reached_sent = fm.mission.reached_n
            self.publish_status()

    def _view(self) -> bytes:
        """The VIEW message of the last state: the reference sampled at its time, the controller's aux."""
        ap = self.ap
        ref = ap.fm.ref
        r = ref.sample(self._t_state) if ref is not None else np.full(REF_SIZE, np.nan)
        return msg.encode(msg.Kind.VIEW, {"r": r, "aux": ap.ctl.aux, "u": self._u_state, "flew": int(ap._flew)},
                          seq=self.last_seq, t_ns=self._t_ns_state, vehicle=self.vid)

    def on_bad_state(self, err: msg.MessageError) -> None:
        """This vehicle's record of the fleet's states was refused (counted; no command for it)."""
        self.drops.drop(topics.STATES.name, err)

    def state_age(self) -> float | None:
        return None if self.last_state_wall is None else self.wall() - self.last_state_wall

    # --- periodic ----------------------------------------------------------------------------------
    def tick(self) -> None:
        """Between states: held commands, the state-loss failsafe, the status when it is due."""
        if self.held:
            for rid, hd in list(self.held.items()):
                self._retry(rid, hd)
        age = self.state_age()
        was = self.ap.failsafes.active
        self.ap.state_age(age)
        if self.ap.failsafes.active != was:
            if self.ap.failsafes.active > was:
                self.log.error("plant state lost: no state for %.2f s (COM_STATE_TO)", age)
            self.publish_status()
        if (age is None or age > STATUS_EVERY_S) and self.wall() - self.last_status_wall > 0.5:
            self.publish_status()

    # --- commands, setpoints, mission items, link ---------------------------------------------------
    def on_command(self, b: bytes) -> None:
        try:
            _, rec = msg.decode(b, msg.Kind.COMMAND)
        except msg.MessageError as exc:
            self.drops.drop(topics.COMMAND.name, exc)
            return
        rid = int(rec["request_id"])
        if rid in self.replied:  # a resend: answer again, do not run it twice
            self.out.reply(self.replied[rid])
            return
        if rid in self.held:  # a resend of a held command: it is still running
            return
        self.held[rid] = Held(self.wall(), b, self.ap.t)
        self._retry(rid, self.held[rid])

    def _retry(self, rid: int, hd: Held) -> None:
        """Run a held command if it can run now; else say so (IN_PROGRESS), or give up."""
        _, rec = msg.decode(hd.payload, msg.Kind.COMMAND)
        cmd, name = int(rec["command"]), msg.text(rec["name"])
        p = tuple(float(v) for v in rec["params"])
        now = self.wall()
        ap = self.ap
        if cmd in (Command.MISSION_SET, Command.RALLY_SET, Command.FENCE_SET) and all(map(math.isfinite, p[:2])) and \
                not ap.fm.mission.store.complete(int(p[0]), int(p[1])) and now - hd.first_wall < MISSION_ITEMS_WAIT_S:
            return  # its items may still be on their way (another key)
        if cmd in NEEDS_FLIGHT and Kernels.FLIGHT not in self.kernels.loaded:
            k = self.kernels
            if k.failed or now - hd.first_wall > FLIGHT_WAIT_S:
                del self.held[rid]
                return self._reply(rid, cmd, Result.FAILED, f"flight kernels not loaded: {k.failed or 'timeout'}")
            ap.fm.takeoff_pending(ap.t)  # armed and waiting to take off: no auto-disarm meanwhile
            if now - hd.last_progress >= PROGRESS_EVERY_S:
                hd.last_progress = now
                pct = 100.0 * k.done / k.total if k.total else math.nan
                self._reply(rid, cmd, Result.IN_PROGRESS, "flight kernels loading (first start only)", pct,
                            cache=False)
            return
        del self.held[rid]
        if cmd == Command.LIST_GET:
            r, text = self._list_get(p[0])
            return self._reply(rid, cmd, r, text)
        # judged as PX4 would have judged it on arrival: the time it waited for the flight kernels (a first
        # start's compile, which PX4 does not have) is not offboard silence (a script that sent ONE setpoint
        # and waits for the answer before it streams the next, as MAVSDK's examples' flow does)
        ap.fm.offboard.excuse(hd.first_t, ap.t)
        r, text, value = ap.command(cmd, p, name, self.state_age() or 0.0)
        if ap.injected:
            self._send_faults(rid)
        if cmd in (Command.PARAM_GET, Command.PARAM_SET, Command.PARAM_LIST):
            names = [s.name for s in SPECS] if cmd == Command.PARAM_LIST else \
                ([name] if name in ap.params.values else [])
            for nm in names:
                self.publish_param(nm, rid)
            if cmd == Command.PARAM_SET:
                ap.params.take_changed()  # published just now, with the request's id
        if r != Result.ACCEPTED:
            self.log.info("command %d refused (%s): %s", cmd, r.name, text)
        elif cmd in KIND_OF_COMMIT:  # a list changed: kept, and the bridge told (before the reply)
            self._lists_changed(KIND_OF_COMMIT[cast(Command, cmd)])  # an int key finds the IntEnum's
        self._reply(rid, cmd, r, text, value)
        self.publish_status()

    # --- the lists (autopilot/lists.py) ---------------------------------------------------------------
    def restore_lists(self) -> list[str]:
        """At start: the saved lists back in force (through the same checks as an upload), then
        published; what could not be restored (also told as a warning)."""
        try:
            saved = self.lists_file.load()
        except ListFileError as exc:
            problems = [str(exc)]
        else:
            problems = restore(self.ap.fm.mission.store, saved,
                               lambda c, p: self.ap.command(c, p, "")[:2])
        for why in problems:
            self.log.error("%s", why)
            self.ap.fm.event(why, Severity.WARNING)
        self.publish_lists()
        return problems

    def publish_lists(self, kinds=None) -> None:
        """The lists in force (``kinds``; None: all), each item as uploaded, on topics.LISTS."""
        if self.out.lists is None:
            return
        for kind, (lid, items) in lists_of(self.ap.fm.mission.store).items():
            if kinds is None or kind in kinds:
                for rec in records(kind, lid, items):
                    self.out.lists(msg.encode(msg.Kind.MISSION_ITEM, rec, seq=0, t_ns=int(self.ap.t * 1e9),
                                              vehicle=self.vid))

    def _lists_changed(self, kind) -> None:
        try:
            self.lists_file.save(lists_of(self.ap.fm.mission.store))
        except OSError as exc:  # in force still, only not kept: say so
            why = f"lists not saved to {self.lists_file.path}: {exc}"
            self.log.error("%s", why)
            self.ap.fm.event(why, Severity.WARNING)
        self.publish_lists((kind,))

    def _list_get(self, kind: float) -> tuple[Result, str]:
        """LIST_GET: publish one list (p0 a ListKind) or all (NaN)."""
        if math.isnan(kind):
            self.publish_lists()
            return Result.ACCEPTED, ""
        try:
            k = msg.ListKind(int(kind))
        except ValueError:
            return Result.DENIED, f"list {kind:g}: no such list"
        self.publish_lists((k,))
        return Result.ACCEPTED, ""

    def _send_faults(self, rid: int) -> None:
        """The faults of accepted injections, to the plant, to apply at once."""
        for req in self.ap.injected:
            for f in req.faults:
                if self.out.fault is None:
                    self.log.warning("failure injection %s: no plant to send it to", f.describe())
                    continue
                rec = {"kind": int(f.kind), "instance": f.instance, "value": f.value, "value2": f.value2}
                self.out.fault(msg.encode(msg.Kind.FAULT, rec, seq=rid, t_ns=0, vehicle=self.vid))
                self.log.warning("failure injected: %s", f.describe())
        self.ap.injected.clear()

    def _reply(self, rid: int, cmd: int, r: Result, text: str, value: float = math.nan, cache: bool = True) -> None:
        b = msg.encode(msg.Kind.REPLY, {"request_id": rid, "command": cmd, "result": int(r), "value": value,
                                        "text": text}, seq=rid, t_ns=int(self.ap.t * 1e9), vehicle=self.vid)
        if cache:
            self.replied[rid] = b
            while len(self.replied) > REPLY_CACHE:
                self.replied.pop(next(iter(self.replied)))
        self.out.reply(b)

    def on_setpoint(self, b: bytes) -> None:
        """An offboard setpoint: checked and kept (the flight manager pairs and flies the fresh ones)."""
        fm = self.ap.fm
        try:
            _, rec = msg.decode(b, msg.Kind.SETPOINT)
        except msg.MessageError as exc:
            self.drops.drop(topics.SETPOINT.name, exc)
            fm.rejected_setpoints += 1
            fm.event(f"setpoint rejected: {exc}", Severity.WARNING)
            self.publish_status()
            return
        if self.ap.y is None:
            return
        n = fm.n_events
        if fm.setpoint(rec, self.ap.t, self.ap.y) and fm.n_events != n:  # a refusal told (at most 1/s per reason)
            self.publish_status()

    def on_manual(self, b: bytes) -> None:
        """The sticks (MANUAL_CONTROL, normalised by the bridge)."""
        try:
            _, rec = msg.decode(b, msg.Kind.MANUAL)
        except msg.MessageError as exc:
            self.drops.drop(topics.MANUAL.name, exc)
            return
        why = self.ap.fm.on_sticks(rec, self.ap.t)
        if why and self.wall() - self._sticks_logged > 10.0:
            self._sticks_logged = self.wall()
            self.log.info("%s", why)

    def on_target(self, b: bytes) -> None:
        """A target to follow (FOLLOW_TARGET, as world ENU)."""
        try:
            _, rec = msg.decode(b, msg.Kind.TARGET)
        except msg.MessageError as exc:
            self.drops.drop(topics.TARGET.name, exc)
            return
        self.ap.fm.on_target(rec["pos_w"], rec["vel_w"] if rec["vel_valid"] else None, self.ap.t)

    def on_mission_item(self, b: bytes) -> None:
        try:
            _, rec = msg.decode(b, msg.Kind.MISSION_ITEM)
            why = self.ap.fm.mission.store.stage(int(rec["mission_id"]), int(rec["seq"]), int(rec["count"]),
                                                 item_from_record(rec))
        except msg.MessageError as exc:
            self.drops.drop(topics.MISSION.name, exc)
            why = str(exc)
        except ValueError as exc:
            why = str(exc)
        if why:  # the commit will then find the item missing and say so
            self.log.warning("mission item refused: %s", why)

    def on_ext_vision(self, b: bytes) -> None:
        """An external pose from MAVLink (the bridge validated and converted it): to the estimator
        when EKF_EV_SRC takes MAVLink vision; else counted as ignored (logged at most every 10 s)."""
        try:
            h, rec = msg.decode(b, msg.Kind.EXT_VISION)
        except msg.MessageError as exc:
            self.drops.drop(topics.EXT_VISION.name, exc)
            return
        src = self.ev_source()
        if self.estimator is None or src == EvSrc.SIMULATED:
            self.ev_ignored += 1
            if self.wall() - self._ev_ignored_logged > 10.0:
                self._ev_ignored_logged = self.wall()
                why = "flying on the truth" if self.estimator is None else "EKF_EV_SRC is 0 (simulated vision only)"
                self.log.info("external vision from MAVLink ignored: %s (%d so far)", why, self.ev_ignored)
            return
        pos_sigma, att_sigma = float(rec["pos_sigma_m"]), float(rec["att_sigma_rad"])
        ok = self.estimator.add_external_pose(
            h.t_ns * 1e-9, np.array(rec["pos_w"]), np.array(rec["q_wb"]),
            pos_sigma if math.isfinite(pos_sigma) else None, att_sigma if math.isfinite(att_sigma) else None)
        if not ok:
            self.drops.drop(topics.EXT_VISION.name, msg.MessageError(
                "refused_by_estimator", f"capture t={h.t_ns * 1e-9:.3f} s: not finite or badly normalised"))

    def on_link(self, b: bytes) -> None:
        try:
            h, rec = msg.decode(b, msg.Kind.LINK_STATUS)
        except msg.MessageError as exc:
            self.drops.drop(topics.LINK.name, exc)
            return
        self.ap.on_link(h.t_ns * 1e-9, bool(rec["gcs_heard"]), float(rec["gcs_hb_age_s"]))

    def on_battery(self, b: bytes) -> None:
        """The plant's battery reading (plant/battery.py), made at the header's simulated time."""
        try:
            h, rec = msg.decode(b, msg.Kind.BATTERY)
            r = BatteryReading(float(rec["voltage_v"]), float(rec["current_a"]), float(rec["consumed_mah"]),
                               float(rec["remaining"]), float(rec["capacity_mah"]), int(rec["cells"]))
        except msg.MessageError as exc:
            self.drops.drop(topics.BATTERY.name, exc)
            return
        self.ap.on_battery(h.t_ns * 1e-9, r)

    def sim_battery(self) -> None:
        """PX4 SITL's SIM_BAT_DRAIN and SIM_BAT_MIN_PCT, to the plant when they differ from what it was
        last sent (at the first state, and after a PARAM_SET): the plant's pack takes them."""
        p = self.ap.params
        want = (p["SIM_BAT_DRAIN"], p["SIM_BAT_MIN_PCT"])
        if want == self._sim_bat_sent or self.out.fault is None:
            return
        self._sim_bat_sent = want
        rec = {"kind": int(FaultKind.BATTERY_SIM), "instance": 0, "value": want[0], "value2": want[1]}
        self.out.fault(msg.encode(msg.Kind.FAULT, rec, seq=0, t_ns=0, vehicle=self.vid))

    # --- out ---------------------------------------------------------------------------------------
    def publish_param(self, name: str, rid: int) -> None:
        spec = SPECS[SPEC_INDEX[name]]
        self.out.param(msg.encode(msg.Kind.PARAM, {
            "index": SPEC_INDEX[name], "count": len(SPECS), "value": self.ap.params[name],
            "ptype": int(msg.ParamType.INTEGER if spec.integer else msg.ParamType.REAL),
            "min": spec.lo, "max": spec.hi, "name": name}, seq=rid, t_ns=int(self.ap.t * 1e9), vehicle=self.vid))

    def publish_status(self) -> None:
        """The status; one per event since the last call, so every event's text reaches the bridge
        (a status carries one text, and one update can make several: "offboard lost", "landing")."""
        fm = self.ap.fm
        new = min(fm.n_events - self.events_sent, len(fm.events))
        self.events_sent = fm.n_events
        self._margins = fm.margins()
        for text, severity in fm.events[len(fm.events) - new:-1]:
            self._status(text, severity)
        self._status(fm.text, fm.severity)
        self.last_status_wall = self.wall()

    def _battery_fields(self) -> dict:
        bm = self.ap.battery
        r = bm.reading
        if r is None or not bm.fresh(self.ap.t):
            return {"bat_v": math.nan, "bat_a": math.nan, "bat_mah": math.nan, "bat_rem": math.nan,
                    "bat_time_s": math.nan, "bat_warn": int(bm.warning), "bat_cells": 0}
        return {"bat_v": r.voltage_v, "bat_a": r.current_a, "bat_mah": r.consumed_mah, "bat_rem": r.remaining,
                "bat_time_s": bm.time_remaining_s(), "bat_warn": int(bm.warning), "bat_cells": r.cells}

    def _fence_fields(self) -> dict:
        ap = self.ap
        st = ap.fence_mon.status
        on = ap.fm.fence.defined and ap.fm.fence.action != 0
        t_ms = int(ap.fence_t_s * 1e3) & 0xFFFFFFFF if math.isfinite(ap.fence_t_s) else 0
        return {"fence_on": int(on), "fence_breached": st.breach_status, "fence_count": st.breach_count,
                "fence_type": int(st.breach_type), "fence_t_ms": t_ms}

    def _orbit_fields(self) -> dict:
        o = self.ap.fm.orbit_status()
        if o is None:
            return {"orbit_c_w": np.full(3, np.nan), "orbit_r_m": math.nan, "orbit_v_m_s": math.nan, "orbit_yaw": 0}
        c, r, v, yaw = o
        return {"orbit_c_w": c, "orbit_r_m": r, "orbit_v_m_s": v, "orbit_yaw": yaw}

    def _status(self, text: str, severity: Severity) -> None:
        ap, fm, k = self.ap, self.ap.fm, self.kernels
        ref = fm.ref.sample(ap.t) if fm.ref is not None else None
        lu = self.loop_us[:min(self.n_loop, self.loop_us.size)] if self.n_loop else np.zeros(1)
        age = self.state_age()
        self.out.status(msg.encode(msg.Kind.STATUS, {
            "mode": int(fm.mode), "armed": int(fm.armed), "landed": int(fm.landed),
            "failsafe": int(ap.failsafes.active),
            "x_ref": ref[REF.X] if ref is not None else np.full(3, np.nan),
            "q_ref": ref[REF.Q] if ref is not None else np.full(4, np.nan),
            "v_ref": ref[REF.V] if ref is not None else np.full(3, np.nan),
            "w_ref": ref[REF.W] if ref is not None else np.full(3, np.nan),
            "loop_p50_us": float(np.percentile(lu, 50)), "loop_p99_us": float(np.percentile(lu, 99)),
            "loop_max_us": float(lu.max()), "state_age_s": math.inf if age is None else age,
            "margin": self._margins[0], "a_max_w": self._margins[1],
            "dropped": self.drops.total + (self.fleet_drops.total if self.fleet_drops else 0),
            "rejected_setpoints": fm.rejected_setpoints, "text": text[:msg.TEXT_MAX],
            "mission_id": fm.mission.store.mission_id, "mission_count": len(fm.mission.items),
            "fence_id": fm.mission.store.fence_id, "rally_id": fm.mission.store.rally_id,
            "mission_seq": fm.mission.current if fm.mission.items else -1, "mission_reached": fm.mission.reached,
            "mission_reached_n": fm.mission.reached_n & 0xFFFF, "mission_state": int(fm.mission.state),
            "kernels": int(k.loaded | (Kernels.COMPILING if k.compiling else 0)),
            "kernels_done": min(k.done, 0xFFFF), "kernels_total": min(k.total, 0xFFFF),
            "severity": int(severity), "act_faults": int(ap.fd.latched),
            "sticks": int(fm.sticks.state(ap.t)), **self._orbit_fields(), **self._battery_fields(),
            **self._fence_fields(),
        }, seq=max(self.last_seq, 0), t_ns=int(ap.t * 1e9), vehicle=self.vid))
