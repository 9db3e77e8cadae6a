"""The plant's node: one fleet's physics on the wire, period after period (plant/process.py wires it).

Each control period it publishes the states of all its vehicles in one message (stamped with the
simulated time in ns and the period number as sequence), takes the autopilot's one message of
commands answering it, when plant/pacing.py says, and steps the fleet (plant/fleet.py) with what the
pacer says to apply. On sensors it publishes the vehicles' readings instead (plant/sensor_models.py,
topic SENSORS), and the truth only on TELEMETRY, which the autopilot does not read. A vehicle the
autopilot has no command for (its state was refused) has its rotors stopped; the others fly on.
Faults (plant/faults.py) arrive on Zenoh's thread and are taken between periods.

The node is given its Zenoh session, its logger and its stop flag; the clock it reads is
time.perf_counter (the pacer's wall times), and simulated time is its own.
"""

from __future__ import annotations

import math
import queue
import time
from dataclasses import dataclass
from logging import Logger
from typing import Any

import numpy as np
from numpy.typing import NDArray

from plant.battery import BATTERY_READING_S, battery_message
from plant.fleet import FleetSim
from plant.pacing import Apply, Note, Pacer, PacingConfig
from plant.sensors import Sensors
from tricopter_common import messages as msg
from tricopter_common import topics
from tricopter_common.faults import Fault
from tricopter_common.layout import N_STATE
from tricopter_common.params import ParameterError, PlantConfig
from tricopter_common.receiver import LoopReceiver
from tricopter_common.runtime import Recorder, StopFlag, quiet_gc, realtime_loop, sleep_until, write_npz
from tricopter_common.sensor_params import SensorSuite

Command = tuple[NDArray[np.float64], "NDArray[np.bool_] | None"]  # (U, stopped vehicles or None)


@dataclass(frozen=True)
class NodeOptions:
    """What a plant node runs: its vehicles, rate, timing, and what it records."""

    ids: list[int]
    rate_hz: float
    pacing: PacingConfig
    duration_s: float = 0.0  # 0: until stopped
    record_path: str | None = None  # --record: t, y, u of every period
    timing_path: str | None = None  # --timing: each paced period's wall times
    kernels_loaded: int = 0
    realtime: bool = False
    label: str = ""  # what it flies, for the start's log line


class PlantNode:
    """One plant's fleet, its publishers and its command receiver (see the module's docstring)."""

    def __init__(self, session: Any, log: Logger, stop: StopFlag, opts: NodeOptions, cfg: PlantConfig,
                 y0: NDArray[np.float64], suite: SensorSuite | None, pub_status: list[Any]) -> None:
        self.log, self.stop, self.opts, self.session = log, stop, opts, session
        ids = self.ids = opts.ids
        first, n = ids[0], len(ids)
        self.n = n
        self.pub_status = pub_status
        self.sim = sim = FleetSim(cfg, np.tile(y0, (n, 1)), opts.rate_hz, seeds=list(ids))
        self.fault_q: queue.SimpleQueue[tuple[int, bytes]] = queue.SimpleQueue()
        self.fault_subs = [session.declare_subscriber(
            topics.FAULT.key(v), lambda s, i=i: self.fault_q.put((i, s.payload.to_bytes()))) for i, v in enumerate(ids)]
        on_sensors = suite is not None
        # the exchange: the true states, or (on sensors) only the readings: the truth then goes to
        # TELEMETRY alone, which the autopilot never reads
        self.pub_states = session.declare_publisher((topics.SENSORS if on_sensors else topics.STATES).key(first),
                                                    express=True)
        self.sensors = None
        if suite is not None:
            from plant.sensor_models import SensorModels

            # vehicle v's sensors are seeded with seed + v: its readings do not depend on the fleet
            self.sensors = [SensorModels(suite.replace(seed=suite.seed + v), opts.rate_hz, cfg.vehicle.g) for v in ids]
            self.enc_read = msg.BatchEncoder(msg.Kind.READINGS, first, n)
            self.rd_r, self.rd_mode = self.enc_read.rec["r"], self.enc_read.rec["plant_mode"]
        self.pub_tel = [session.declare_publisher(topics.TELEMETRY.key(v)) for v in ids]
        self.pub_bat = ([session.declare_publisher(topics.BATTERY.key(v)) for v in ids]
                        if sim.battery is not None else [])
        self.bat_every = max(1, round(BATTERY_READING_S * opts.rate_hz))
        # the commands are read on this thread (tricopter_common/receiver.py) and decoded in place
        self.rx = LoopReceiver(session, topics.ACTUATORS.key(first))
        self.dec_act = msg.BatchDecoder(msg.Kind.ACTUATORS, first, n)
        self.act_u, self.act_seq = self.dec_act.field("u"), self.dec_act.field("state_seq")
        self.seq_ok = np.zeros(n, dtype=bool)
        self.all_ok_bytes = np.ones(n, dtype=bool).tobytes()
        self.drops = msg.DropCounter(log)
        self.rec = Recorder(t=(), y=(n, N_STATE), u=(n, 9)) if opts.record_path else None
        self.pacer = Pacer(opts.pacing, 0.0)
        self.enc_states = msg.BatchEncoder(msg.Kind.STATES, first, n)
        self.st_y, self.st_u = self.enc_states.rec["y"], self.enc_states.rec["u_applied"]
        self.st_mode = self.enc_states.rec["plant_mode"]
        self.sent_mode: int | None = None  # the plant_mode in the STATES buffer
        self.enc_tel = [msg.FastEncoder(msg.Kind.STATE, v) for v in ids]
        # one noise generator per vehicle, each seeded alike: a vehicle's noise does not depend on the fleet
        self.noise = [Sensors(cfg.noise) for _ in ids] if cfg.noise.enabled else None
        self.no_stop = np.zeros(n, dtype=bool)
        # --record: a step's row (time and state before it, what it applied) is written after the next
        # states are sent, while the autopilot computes, not between a command and the next states
        self.rec_y_before = np.empty((n, N_STATE))
        self.rec_t_before = 0.0
        self.rec_pending = False
        self.hold_u = np.zeros((n, 9))  # paced: the last command, held when one is late
        self.cmd_hold: Command = (self.hold_u, None)
        self.tim: dict[str, list[Any]] = {"start": [], "late": [], "pub": [], "cmd": []}  # --timing
        self._last_status = -1.0  # simulated time of the last periodic status
        self.wall0 = time.perf_counter()
        log.info("vehicle%s %s: %s; listening for actuator commands on %s", "s" if n > 1 else "",
                 f"{first}-{ids[-1]}" if n > 1 else first, opts.label, topics.ACTUATORS.key(first))

    @property
    def mode(self) -> msg.PlantMode:
        return self.pacer.mode

    # --- out ------------------------------------------------------------------------------------------
    def publish_states(self) -> None:
        sim = self.sim
        Y = sim.Y if self.noise is None else np.array([s.measure(y) for s, y in zip(self.noise, sim.Y, strict=True)])
        mode = int(self.mode)
        if self.sensors is not None:
            for i, sm in enumerate(self.sensors):
                self.rd_r[i] = sm.read(sim.Y[i], sim.k)
                if sim.faults[i].dropped:
                    sim.faults[i].readings(self.rd_r[i])
            if mode != self.sent_mode:
                self.rd_mode[:] = self.sent_mode = mode
            self.pub_states.put(self.enc_read.pack(sim.k, sim.t_ns))
        else:
            self.st_y[:] = Y  # into the preallocated message
            self.st_u[:] = sim.U
            if mode != self.sent_mode:
                self.st_mode[:] = self.sent_mode = mode
            self.pub_states.put(self.enc_states.pack(sim.k, sim.t_ns))
        if self.pub_bat and sim.k % self.bat_every == 0:
            self.publish_battery()
        if sim.k % topics.TELEMETRY_DECIMATION == 0:
            for i, (enc, pub) in enumerate(zip(self.enc_tel, self.pub_tel, strict=True)):
                enc.set("plant_mode", mode)
                pub.put(enc.pack(sim.k, sim.t_ns, Y[i], sim.U[i]))

    def publish_battery(self) -> None:
        assert self.sim.battery is not None
        for i, (v, pub) in enumerate(zip(self.ids, self.pub_bat, strict=True)):
            pub.put(battery_message(self.sim.battery, i, self.sim.k, self.sim.t_ns, v))

    def publish_status(self, text: str = "") -> None:
        sim = self.sim
        rtf = sim.t / max(time.perf_counter() - self.wall0, 1e-9)
        for v, pub in zip(self.ids, self.pub_status, strict=True):
            pub.put(msg.encode(msg.Kind.PLANT_STATUS, {
                "mode": int(self.mode), "dropped": self.drops.total, "timeouts": self.pacer.timeouts,
                "speed": self.opts.pacing.speed, "rtf": rtf, "kernels_done": self.opts.kernels_loaded,
                "kernels_total": self.opts.kernels_loaded, "text": text}, seq=sim.k, t_ns=sim.t_ns, vehicle=v))

    # --- in -------------------------------------------------------------------------------------------
    def take_command(self, want_seq: int, timeout: float) -> Command | None:
        """The commands answering states want_seq, (U, stopped), waiting up to timeout (wall s);
        None if none came."""
        deadline = time.perf_counter() + timeout
        dec, ok, ids = self.dec_act, self.dec_act.ok, self.ids
        while True:
            b = self.rx.recv(deadline - time.perf_counter())
            if b is None:
                return None
            try:
                seq, _ = dec.decode(b)  # in place: act_u, act_seq, ok
            except msg.MessageError as exc:
                self.drops.drop(topics.ACTUATORS.name, exc)
                continue
            if not dec.all_ok:  # counted whatever period it answers; those vehicles' rotors stop
                self.drops.drop(topics.ACTUATORS.name, msg.MessageError(
                    "non_finite", f"vehicles {[ids[i] for i in np.flatnonzero(~ok)]}: rotors stopped"))
            if seq != want_seq:
                continue  # a command for an older state (after a free-run): stale, drop it silently
            np.equal(self.act_seq, want_seq, out=self.seq_ok)
            if dec.all_ok and self.seq_ok.tobytes() == self.all_ok_bytes:
                return self.act_u, None  # the decoder's buffer: used (or copied) before the next decode
            return self.act_u, ~ok | ~self.seq_ok

    def take_faults(self) -> None:
        """The faults received since the last period, given to their vehicles (a bad one is counted)."""
        while not self.fault_q.empty():
            i, b = self.fault_q.get_nowait()
            try:
                h, rec_f = msg.decode(b, msg.Kind.FAULT)
                # Fault.__post_init__ takes an int kind (checks it, makes it a FaultKind)
                f = Fault(int(rec_f["kind"]),  # pyright: ignore[reportArgumentType]
                          int(rec_f["instance"]), float(rec_f["value"]), max(int(h.t_ns), 0), float(rec_f["value2"]))
            except msg.MessageError as exc:
                self.drops.drop(topics.FAULT.name, exc)
                continue
            except ParameterError as exc:
                self.drops.drop(topics.FAULT.name, msg.MessageError("bad_fault", str(exc)))
                continue
            self.sim.inject(i, f)

    # --- the step -------------------------------------------------------------------------------------
    def flush_record(self) -> None:
        if self.rec is not None and self.rec_pending:
            self.rec.append(self.rec_t_before, self.rec_y_before, self.sim.U)
            self.rec_pending = False

    def before_step(self) -> None:
        """Once the states are out: the last step's record, and this state for the next one."""
        if self.rec is not None:
            self.flush_record()
            self.rec_t_before = self.sim.t_ns * 1e-9
            self.rec_y_before[:] = self.sim.Y

    def do_step(self, cmd: Command | None) -> None:
        """Advance one period with the commands (None: every rotor stopped), recording what was applied."""
        sim = self.sim
        if not self.fault_q.empty():
            self.take_faults()
        began = sim.step(sim.U, ~self.no_stop) if cmd is None else sim.step(*cmd)
        for i, f in began:
            self.log.warning("t=%.3f s: vehicle %d: fault: %s", sim.t, self.ids[i], f.describe())
            self.publish_status(f"vehicle {self.ids[i]}: fault: {f.describe()}")
        self.rec_pending = self.rec is not None

    def _note(self, note: Note) -> None:
        t = self.sim.t
        if note == Note.ACTUATOR_TIMEOUT:
            self.log.warning("t=%.3f s: no actuator command for %.3f s (simulated): rotors stopped", t,
                             self.opts.pacing.actuator_timeout_s)
        elif note == Note.LOCKSTEP_LOST:
            self.log.warning("t=%.3f s: no actuator command within %.2f s: free-running, rotors stopped", t,
                             self.opts.pacing.grace_s)
        else:
            self.log.info("t=%.3f s: %s", t, note.value)
        self.publish_status(note.value)

    def period(self) -> None:
        """One control period: the states out, the command in as the pacer says, the step."""
        sim, pacer = self.sim, self.pacer
        timing = self.opts.timing_path is not None and pacer.paced  # --timing: the paced periods'
        self.publish_states()
        if self.opts.timing_path is not None:
            self.tim["pub"].append(time.perf_counter() - self.wall0)
        self.before_step()
        if sim.t - self._last_status >= 0.5:
            self.publish_status()
            self._last_status = sim.t
        wait = pacer.wait(sim.k, sim.t, time.perf_counter())
        if wait.sleep_until_s is not None:
            sleep_until(wait.sleep_until_s)
        cmd = self.take_command(sim.k, wait.wait_s)
        if timing:
            self.tim["cmd"].append(time.perf_counter() - self.wall0)
        d = pacer.decide(sim.k, sim.t, cmd is not None, time.perf_counter())
        if d.apply == Apply.COMMAND and pacer.paced:
            assert cmd is not None
            self.hold_u[:] = cmd[0]  # a copy: cmd[0] is the decoder's buffer
            self.cmd_hold = (self.hold_u, cmd[1])
        if d.note is not None:
            self._note(d.note)
        if d.apply == Apply.NOTHING:
            return
        if d.step_at_s is not None:
            sleep_until(d.step_at_s)
        if timing:
            self.tim["start"].append(time.perf_counter() - self.wall0)
            self.tim["late"].append(cmd is None)
        if d.apply == Apply.STOPPED:
            self.do_step(None)
        else:  # paced: the command just copied in, or the one held; lockstep: the command itself
            self.do_step(self.cmd_hold if pacer.paced else cmd)

    # --- the run --------------------------------------------------------------------------------------
    def wait_for_peer(self, wait_s: float) -> None:
        """Start the clock once the autopilot listens (or after wait_s wall seconds; 0: until it does)."""
        t_wait = time.perf_counter()
        limit = math.inf if wait_s <= 0 else wait_s
        while not self.stop and not self.pub_states.matching_status.matching and time.perf_counter() - t_wait < limit:
            time.sleep(0.005)
        if not self.pub_states.matching_status.matching:
            self.log.warning("no autopilot subscribed after %.1f s: starting anyway", wait_s)

    def run(self) -> None:
        """Periods until stopped or --duration; then the records (in any case)."""
        opts, sim = self.opts, self.sim
        n_stop = int(round(opts.duration_s * opts.rate_hz)) if opts.duration_s > 0 else -1
        quiet_gc()
        if opts.realtime:
            realtime_loop(self.log)
        self.wall0 = time.perf_counter()
        self.pacer = Pacer(opts.pacing, self.wall0)
        cpu0 = time.process_time()  # every thread of the process (Zenoh's too), for --record
        self._last_status = -1.0
        try:
            while not self.stop and sim.k != n_stop:
                self.period()
            if sim.k == n_stop:
                self.publish_states()
                self.flush_record()
                if self.rec is not None:
                    self.rec.append(sim.t_ns * 1e-9, sim.Y, np.full((self.n, 9), np.nan))
        finally:
            self.publish_status("stopping")
            wall = time.perf_counter() - self.wall0
            cpu = time.process_time() - cpu0
            self.log.info("stopped at t=%.3f s after %.2f s wall (%.1fx real time); %d dropped, %d timeouts",
                          sim.t, wall, sim.t / max(wall, 1e-9), self.drops.total, self.pacer.timeouts)
            self._write_records(wall, cpu)

    def _write_records(self, wall: float, cpu: float) -> None:
        opts, sim = self.opts, self.sim
        if opts.timing_path:
            m = len(self.tim["start"])
            write_npz(opts.timing_path, start_s=np.array(self.tim["start"]), late=np.array(self.tim["late"]),
                      pub_s=np.array(self.tim["pub"][:m]), cmd_s=np.array(self.tim["cmd"][:m]),
                      period_s=sim.dt / max(opts.pacing.speed, 1e-9))
        if self.rec is not None:  # y (periods, vehicles, 34), u (periods, vehicles, 9)
            assert opts.record_path is not None  # self.rec is made only with --record
            self.flush_record()  # stopped after a step
            write_npz(opts.record_path, t=self.rec.array("t"), y=self.rec.array("y"), u=self.rec.array("u"),
                      wall_s=wall, cpu_s=cpu, vehicle_ids=np.array(self.ids))
            self.log.info("recorded %d periods to %s", self.rec.n, opts.record_path)

    def close(self) -> None:
        self.rx.close()
        for sub in self.fault_subs:
            sub.undeclare()
