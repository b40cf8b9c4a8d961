"""The fault matrix: every fault class injected into the simulated machine, on a fake clock.

One :class:`Rig` is the machine's PC and PLC as they run: the real
:class:`~excavator_control.can.bridge.CanBridge`, the real :class:`~excavator_control.can.plc.PlcSim`
around the simulated plant, and the :class:`~excavator_control.can.link.ControlLink` the one-process
ROS stack runs (EKF + MPC per sample), joined by a simulated wire that carries the real frames. Time is
an event queue (PLC scans every Ts, frames on the wire, the controller's compute time, the bridge
node's keep-alive at its own phase), so every run is exact and repeatable, and a fault's onset
can be placed anywhere in the 10 ms cycle.

Each :class:`FaultCase` is run with its onset swept over the cycle's phase (:func:`run_case`):

1. the machine tracks the excavation; at ``onset`` (a time within a cycle) the fault starts;
2. *reaction*: the first PLC scan from which the valves are at zero (and stay there), measured from the
   onset, against the case's budget; the plant's largest stroke change in between;
3. *interlock*: the cause is removed; the valves must stay at zero;
4. *recovery*: the deliberate re-enable (:meth:`CanBridge.enable`, which sends the PLC's Reset) — the
   valves move again, the controller restarting from zero (the first model input within one rate step).

:func:`run_matrix` runs all cases and returns the table ``excavator-faults`` prints.
"""
from __future__ import annotations

import collections
import dataclasses
import heapq
import itertools
import math
import threading
from dataclasses import dataclass
from typing import Callable

import can
import numpy as np

from excavator_control.can.bridge import CanBridge
from excavator_control.can.link import ControlLink
from excavator_control.can.plc import PlcSim
from excavator_control.can.protocol import COMMAND_FRAME, SENSOR_FRAMES
from excavator_control.control.reference import NS, from_reference
from excavator_control.params.config import Config
from excavator_control.params.schema import JOINTS

WIRE_S = 0.00025  # one 8-byte frame at 500 kbit/s
COMPUTE_S = 0.002  # sample -> command on the PC (EKF + MPC; measured 1-2 ms)
TIMER_PHASE_S = 0.0037  # the bridge node's keep-alive (every Ts), not synchronised with the PLC
ONSET_S = 2.0  # the machine is moving by then
OBSERVE_S = 0.6  # fault present
INTERLOCK_S = 0.3  # cause removed, no re-enable yet
RECOVER_S = 0.5  # after the re-enable
MOVING_A = 1e-6  # a valve current beyond this is "not zero"


class _Wire:
    """One end of the simulated bus: ``send`` puts the frame on the wire (delivered WIRE_S later, in
    order), ``recv`` reads what has arrived. The bridge's own receive thread only idles here: the rig
    delivers its frames with :meth:`CanBridge.on_message` at the simulated time."""

    def __init__(self, rig: "Rig", side: str):
        self.rig, self.side = rig, side
        self.inbox: collections.deque = collections.deque()
        self._closed = threading.Event()

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self.side == "pc" and self.rig.send_error is not None:
            raise self.rig.send_error
        self.rig.transmit(self.side, msg)

    def recv(self, timeout: float | None = None) -> can.Message | None:
        if self.side == "pc":  # the bridge's receive thread: nothing arrives this way
            self._closed.wait(timeout if timeout is not None else 0.1)
            return None
        return self.inbox.popleft() if self.inbox else None

    def shutdown(self) -> None:
        self._closed.set()


class _Sensors:
    """The plant as the PLC reads it, with a fault's ``modify(measurement) -> measurement`` applied."""

    def __init__(self, plant):
        self.plant = plant
        self.modify: Callable | None = None

    def measure(self):
        m = self.plant.measure()
        return self.modify(m) if self.modify is not None else m

    def step(self, currents) -> None:
        self.plant.step(currents)


class Rig:
    """The PC and the simulated PLC + plant on a fake clock (module docstring)."""

    def __init__(self, cfg: Config, kind: str = "anmpc", *, timer_phase_s: float = TIMER_PHASE_S,
                 compute_s: float = COMPUTE_S, scenario_file: str | None = None):
        from excavator_control.planning.planner import plan  # noqa: PLC0415 - scipy splines
        from excavator_control.sim.closed_loop import make_cycle  # noqa: PLC0415
        from excavator_control.sim.machine import simulated_plant  # noqa: PLC0415

        self.cfg, self.ts, self.compute_s = cfg, cfg.sample_time_s, compute_s
        self.now = 0.0
        self._sim_t = 0.0
        self._events: list = []
        self._seq = itertools.count()
        self._wire_free = {"pc": 0.0, "plc": 0.0}
        self.reference = plan(cfg)
        self.plant = simulated_plant(cfg, scenario_file)
        self.sensors = _Sensors(self.plant)
        self.send_error: BaseException | None = None  # what the PC's send() raises (a fault)
        self.plc_bus = _Wire(self, "plc")
        self.plc = PlcSim(cfg.cylinders, self.sensors, self.plc_bus, ts=self.ts, protocol=cfg.protocol,
                          watchdog_timeout_s=cfg.simulation.watchdog_timeout_s,
                          heartbeat_timeout_s=cfg.simulation.heartbeat_timeout_s)
        self.bridge = CanBridge(cfg.bridge, cfg.cylinders, cfg.protocol, bus_factory=lambda: _Wire(self, "pc"),
                                clock=lambda: self.now, on_sample=self._on_sample, ts=self.ts)
        self.cycle = make_cycle(cfg, kind)
        self.cycle.controller.set_trajectory(from_reference(self.reference, 0))
        self.link = ControlLink(self.bridge, self.cycle, self.ts)
        # what a fault can break
        self.controller_alive = True
        self.bridge_alive = True
        self.to_plc: Callable[[can.Message], can.Message | None] | None = None  # wire filter PC -> PLC
        self.to_pc: Callable[[can.Message], can.Message | None] | None = None  # wire filter PLC -> PC
        self.plc_clock_offset = 0.0
        self.bridge_clock_offset = 0.0
        self.plc_running = True
        # records: each PLC scan (time, valves, plant strokes), each command (time, model inputs)
        self.scans: list[tuple[float, np.ndarray, np.ndarray]] = []
        self.commands: list[tuple[float, np.ndarray, str]] = []
        self.bridge.start()
        self._schedule(0.0, self._plc_scan)
        self._schedule(timer_phase_s, self._keepalive)

    # -- the event queue --------------------------------------------------------------------------
    def _schedule(self, t: float, fn: Callable, *args) -> None:
        heapq.heappush(self._events, (t, next(self._seq), fn, args))

    def at(self, t: float, fn: Callable, *args) -> None:
        """Run ``fn(*args)`` at simulated time ``t`` (a fault's onset, its removal, a re-enable)."""
        self._schedule(t, fn, *args)

    def run_until(self, t_end: float) -> None:
        while self._events and self._events[0][0] <= t_end:
            t, _, fn, args = heapq.heappop(self._events)
            self.now = t + self.bridge_clock_offset
            self._sim_t = t
            fn(*args)
        self.now = t_end + self.bridge_clock_offset
        self._sim_t = t_end

    @property
    def t(self) -> float:
        """Simulated (true) time [s]."""
        return self._sim_t

    def transmit(self, side: str, msg: can.Message) -> None:
        """A frame sent by ``side`` arrives at the other end after the wire's queue and WIRE_S."""
        t = max(self._sim_t, self._wire_free[side]) + WIRE_S
        self._wire_free[side] = t
        self._schedule(t, self._deliver, side, msg)

    def _deliver(self, side: str, msg: can.Message) -> None:
        flt = self.to_plc if side == "pc" else self.to_pc
        if flt is not None:
            msg = flt(msg)
            if msg is None:
                return
        if side == "pc":
            self.plc_bus.inbox.append(msg)
        elif self.bridge_alive:
            self.bridge.on_message(msg)

    # -- the machine's parts ------------------------------------------------------------------------
    def _plc_scan(self) -> None:
        if self.plc_running:
            out = self.plc.tick(self._sim_t + self.plc_clock_offset)
            self.scans.append((self._sim_t, out.valves.copy(), np.array(self.plant.state[:, 0])))
        self._schedule(self._sim_t + self.ts, self._plc_scan)

    def _keepalive(self) -> None:
        """The bridge node's timer: the cycle on the prediction for an overdue sample, and a frame every
        Ts when the control cycle sent none."""
        if self.bridge_alive and self.controller_alive:
            out = self.link.on_timer(self.now, int(round(self.now * NS)))
            if out is not None and out.cycle.control is not None:
                self.commands.append((self._sim_t, out.cycle.control.model_inputs.copy(), out.cycle.control.reason))
        if self.bridge_alive and self.now - self.bridge.last_sent_at >= 0.9 * self.ts:
            self.bridge.tick()
        self._schedule(self._sim_t + self.ts, self._keepalive)

    def _on_sample(self, sample) -> None:
        """The bridge's sample callback: the control cycle computes, and sends COMPUTE_S later."""
        if not self.controller_alive:
            return
        out = self.link.compute(sample, int(round(self.now * NS)))
        self._schedule(self._sim_t + self.compute_s, self._send, out, sample)

    def _send(self, out, sample) -> None:
        if not (self.controller_alive and self.bridge_alive):
            return
        self.link.send(out, sample)
        c = out.control
        if c is not None:
            self.commands.append((self._sim_t, c.model_inputs.copy(), c.reason))

    def enable(self) -> tuple[bool, str]:
        """The deliberate re-enable (the bridge's ``~/enable`` service)."""
        return self.bridge.enable()

    def close(self) -> None:
        self.bridge.close()

    # -- what happened ------------------------------------------------------------------------------
    def valves(self, t0: float, t1: float) -> list[tuple[float, np.ndarray, np.ndarray]]:
        return [s for s in self.scans if t0 <= s[0] < t1]


@dataclass(frozen=True)
class FaultCase:
    """One row of the matrix: what breaks, what must stop it, within what time, and how it recovers."""

    name: str
    what: str  # the fault, in words
    reaction: str  # who stops the machine, and why
    budget_s: float  # onset -> zero current at the valves
    inject: Callable[[Rig], None]
    clear: Callable[[Rig], None] = lambda rig: None
    recovery: str = "re-enable (~/enable)"
    stops: bool = True  # False: the machine must keep tracking (a fault the design rides through)
    observe_s: float = OBSERVE_S  # how long the fault is present
    travel_budget_mm: float = math.inf  # the largest stroke change allowed before the zero


@dataclass
class PhaseResult:
    phase_s: float
    reaction_s: float  # onset -> first zero scan (nan: never stopped)
    moved_mm: float  # largest plant stroke change between onset and the zero
    stayed_zero: bool  # zero from the reaction until the re-enable, cause removed included
    recovered: bool  # moving again after the re-enable
    first_input_a: float  # largest |u| of the first commands after the re-enable (rate limited from 0)
    bridge_fault: str  # the bridge's latched fault
    plc_faults: str  # the PLC's latched faults
    error: str = ""


@dataclass
class CaseResult:
    case: FaultCase
    phases: list[PhaseResult]

    @property
    def reaction_max_s(self) -> float:
        r = [p.reaction_s for p in self.phases]
        return max(r) if all(math.isfinite(x) for x in r) else math.inf

    @property
    def passed(self) -> bool:
        c = self.case
        for p in self.phases:
            if p.error:
                return False
            if not c.stops:
                if math.isfinite(p.reaction_s):
                    return False
                continue
            if not (p.reaction_s <= c.budget_s + 1e-9 and p.moved_mm <= c.travel_budget_mm and p.stayed_zero
                    and p.recovered and p.first_input_a <= self.rate_limit + 1e-9):
                return False
        return True

    rate_limit: float = 0.1  # A per sample (Table 4's delta u): set by run_case

    def row(self) -> dict:
        c = self.case
        faults = sorted({p.bridge_fault for p in self.phases if p.bridge_fault})
        plc = sorted({p.plc_faults for p in self.phases if p.plc_faults})
        return {"fault": c.name, "what": c.what, "reaction": c.reaction,
                "time_to_zero_ms_max": self.reaction_max_s * 1e3 if c.stops else None,
                "budget_ms": c.budget_s * 1e3 if c.stops else None,
                "moved_mm_max": max(p.moved_mm for p in self.phases),
                "travel_budget_mm": c.travel_budget_mm if math.isfinite(c.travel_budget_mm) else None,
                "bridge_fault": ", ".join(faults), "plc_faults": ", ".join(plc), "recovery": c.recovery,
                "stayed_zero": all(p.stayed_zero for p in self.phases),
                "recovered": all(p.recovered for p in self.phases),
                "phases": len(self.phases), "passed": self.passed,
                "errors": [p.error for p in self.phases if p.error]}


# -- the fault classes --------------------------------------------------------------------------------
def _modify_stroke(joint: str, fn: Callable[[float], float]) -> Callable:
    i = JOINTS.index(joint)

    def modify(m):
        y = np.array(m.strokes, dtype=float)
        y[i] = fn(y[i])
        return dataclasses.replace(m, strokes=y)
    return modify


def _freeze_stroke(rig: Rig, joint: str) -> None:
    frozen = float(rig.plant.measure().strokes[JOINTS.index(joint)])
    rig.sensors.modify = _modify_stroke(joint, lambda y: frozen)


def _chamber(joint: str, value: float) -> Callable:
    i = JOINTS.index(joint)

    def modify(m):
        p = np.array(m.p_piston, dtype=float)
        p[i] = value
        return dataclasses.replace(m, p_piston=p)
    return modify


def _corrupt_every(rig: Rig, side: str, n: int) -> None:
    """Flip the CRC byte of every n-th frame on the wire (the command to the PLC, or the PLC's frames)."""
    count = itertools.count(1)
    ids = {rig.bridge.protocol.frames[COMMAND_FRAME].frame_id} if side == "pc" else \
        {rig.bridge.protocol.frames[f].frame_id for f in SENSOR_FRAMES}
    crc_byte = {f.frame_id: f.crc_byte for f in rig.bridge.protocol.frames.values()}

    def flt(msg):
        if msg.arbitration_id in ids and next(count) % n == 0:
            data = bytearray(msg.data)
            data[crc_byte[msg.arbitration_id]] ^= 0x5A
            msg = can.Message(arbitration_id=msg.arbitration_id, data=bytes(data), is_extended_id=msg.is_extended_id)
        return msg
    if side == "pc":
        rig.to_plc = flt
    else:
        rig.to_pc = flt


def _drop_cycles(rig: Rig, n: int) -> None:
    """The next ``n`` PLC cycles never reach the PC (all four frames lost), then the link is healthy."""
    left = {"frames": 4 * n, "started": False}
    ids = {rig.bridge.protocol.frames[f].frame_id for f in SENSOR_FRAMES}
    first = rig.bridge.protocol.frames[SENSOR_FRAMES[0]].frame_id

    def flt(msg):
        left["started"] |= msg.arbitration_id == first  # whole cycles, from the next one on
        if left["started"] and msg.arbitration_id in ids and left["frames"] > 0:
            left["frames"] -= 1
            return None
        return msg
    rig.to_pc = flt


def _clear_wire(rig: Rig) -> None:
    rig.to_plc = rig.to_pc = None


def _bus_off(rig: Rig) -> None:
    """The cable is pulled: the bridge's controller goes bus-off (error frame), nothing crosses, sends fail."""
    rig.bridge.on_message(can.Message(arbitration_id=0x40, is_error_frame=True, data=bytes(8)))
    rig.to_plc = rig.to_pc = lambda msg: None
    rig.send_error = can.CanOperationError("bus-off")


def _bus_back(rig: Rig) -> None:
    _clear_wire(rig)
    rig.send_error = None


def _send_raises(rig: Rig) -> None:
    """A driver bug: ``send()`` raises RuntimeError (not a CanError) for 50 ms."""
    rig.send_error = RuntimeError("driver bug")
    rig.at(rig.t + 0.05, lambda: setattr(rig, "send_error", None))


def _wrap_estimator(rig: Rig, absurd: np.ndarray) -> None:
    est = rig.cycle.estimator
    original = est.update

    def update(*a, **kw):
        out = original(*a, **kw)
        return absurd.copy() if out is not None else None
    est.update = update
    rig._restore_estimator = lambda: setattr(est, "update", original)


def _wrap_solver(rig: Rig, fn: Callable) -> None:
    mc = rig.cycle.controller.mc
    original = mc.update
    mc.update = lambda est, preview: fn(original, est, preview)
    rig._restore_solver = lambda: setattr(mc, "update", original)


def _nan_command(original, est, preview):
    original(est, preview)
    return np.array([0.5, math.nan, 0.2])


def _raise(original, est, preview):
    raise FloatingPointError("injected solver failure")


def _hold_last_command(rig: Rig) -> None:
    """The bridge repeating itself: its command timeout disabled, the controller dead — the PLC's
    heartbeat check is the only guard left."""
    rig._saved_timeout = rig.bridge.command_timeout
    rig.bridge.command_timeout = math.inf
    rig.controller_alive = False


def _release_hold(rig: Rig) -> None:
    rig.bridge.command_timeout = rig._saved_timeout
    rig.controller_alive = True


def plan_reference(cfg: Config):
    from excavator_control.planning.planner import plan  # noqa: PLC0415 - scipy splines

    return plan(cfg)


def cases(cfg: Config) -> list[FaultCase]:
    """The matrix. Budgets from the fault's onset: a lost command 40 ms (the PLC's heartbeat: no command
    drives the valves longer than 3 scans, 30 ms, plus up to one cycle between the fault and the last
    command it let out); a sample the PC rejects 20 ms (the bridge zeroes in the same cycle, the PLC
    applies it at the next scan); anything else detected 50 ms; a frozen sensor 0.6 s and 10 mm of travel
    (slow motion looks like none for a while: what bounds the harm is the travel)."""
    ts = cfg.sample_time_s
    frozen = 0.6  # slow motion looks like no motion for a while: bounded by the travel it allows (10 mm)
    whole = len(plan_reference(cfg)) * ts - ONSET_S
    plc_bad = 2  # PlcSim's error_max_frames default
    pc_bad = cfg.bridge.error_max_frames
    cyl = cfg.cylinders
    return [
        FaultCase("none", "no fault: the whole excavation", "none: no false stop", 0.0, lambda r: None,
                  recovery="-", stops=False, observe_s=whole),
        FaultCase("controller_dead", "the controller stops computing (process killed, hung)",
                  "PLC heartbeat (3 scans) and the bridge's command timeout", 0.040,
                  lambda r: setattr(r, "controller_alive", False), lambda r: setattr(r, "controller_alive", True),
                  "controller back; re-enable"),
        FaultCase("bridge_repeats", "the bridge repeats its last command, heartbeat frozen (command timeout off)",
                  "PLC heartbeat", 0.040, _hold_last_command, _release_hold, "controller back; re-enable"),
        FaultCase("bridge_hung", "the bridge process hangs: no frames either way",
                  "PLC heartbeat and watchdog", 0.050, lambda r: setattr(r, "bridge_alive", False),
                  lambda r: setattr(r, "bridge_alive", True), "bridge back; re-enable (Reset clears the PLC)"),
        FaultCase("bus_off", "the cable is pulled: bus-off, nothing crosses for 0.6 s",
                  "bridge (bus error, reopen) and PLC heartbeat", 0.050, _bus_off, _bus_back,
                  "bus back, reopened; re-enable"),
        FaultCase("send_raises", "send() raises RuntimeError (a driver bug) for 50 ms",
                  "bridge: caught, counted, bus reopened", 0.050, _send_raises, recovery="re-enable"),
        FaultCase("estop", "E-stop pressed", "PLC (E-stop) and the bridge (FaultEstop)", ts,
                  lambda r: setattr(r.plc, "estop", True), lambda r: setattr(r.plc, "estop", False),
                  "E-stop released; re-enable (Reset)"),
        FaultCase("plc_restart", "the PLC reboots", "PLC (Init) and the bridge (Init after it was up)", ts,
                  lambda r: r.plc.restart(), recovery="re-enable"),
        FaultCase("stroke_nan", "boom stroke sensor broken (NaN): the PLC sends 0 and FaultSensor",
                  "bridge: FaultSensor / stroke jump", 0.020,
                  lambda r: setattr(r.sensors, "modify", _modify_stroke("boom", lambda y: math.nan)),
                  lambda r: setattr(r.sensors, "modify", None), "sensor fixed; re-enable"),
        FaultCase("stroke_range", f"boom stroke reads 0.50 m (cylinder {cyl['boom'].stroke_max:.2f} m, DBC 0.6 m)",
                  "bridge: plausibility (configured range)", 0.020,
                  lambda r: setattr(r.sensors, "modify", _modify_stroke("boom", lambda y: 0.50)),
                  lambda r: setattr(r.sensors, "modify", None), "sensor fixed; re-enable"),
        FaultCase("stroke_jump", "arm stroke jumps by 30 mm (in range)", "bridge: plausibility (rate limit)", 0.020,
                  lambda r: setattr(r.sensors, "modify", _modify_stroke("arm", lambda y: y + 0.03)),
                  lambda r: setattr(r.sensors, "modify", None), "sensor fixed; re-enable"),
        FaultCase("stroke_frozen", "arm stroke frozen (counter rolling) while the arm is driven",
                  "bridge: plausibility (frozen while driven beyond the dead zone)", frozen,
                  lambda r: _freeze_stroke(r, "arm"), lambda r: setattr(r.sensors, "modify", None),
                  "sensor fixed; re-enable", travel_budget_mm=10.0),
        FaultCase("pressure_range", "boom piston pressure reads 60 MPa", "bridge: plausibility (pressure bounds)",
                  0.020, lambda r: setattr(r.sensors, "modify", _chamber("boom", 6.0e7)),
                  lambda r: setattr(r.sensors, "modify", None), "sensor fixed; re-enable"),
        FaultCase("command_crc_every_2nd", "every 2nd command frame's CRC corrupted",
                  f"PLC error rate (> {plc_bad} bad frames / 0.5 s)", (2 * (plc_bad + 1)) * ts + ts,
                  lambda r: _corrupt_every(r, "pc", 2), _clear_wire, "link healthy; re-enable (Reset)"),
        FaultCase("command_crc_every_10th", "every 10th command frame's CRC corrupted",
                  f"PLC error rate (> {plc_bad} bad frames / 0.5 s)", (10 * (plc_bad + 1)) * ts + ts,
                  lambda r: _corrupt_every(r, "pc", 10), _clear_wire, "link healthy; re-enable (Reset)"),
        FaultCase("sensor_crc_every_2nd", "every 2nd PLC frame's CRC corrupted",
                  f"bridge error rate (> {pc_bad} bad frames / {cfg.bridge.error_window_s:g} s), PLC heartbeat",
                  0.040, lambda r: _corrupt_every(r, "plc", 2), _clear_wire, "link healthy; re-enable"),
        FaultCase("samples_lost_2", "two PLC cycles in a row never reach the PC", "none: the cycle runs on the"
                  " EKF's prediction (graceful degradation)", 0.0, lambda r: _drop_cycles(r, 2), recovery="-",
                  stops=False),
        FaultCase("samples_lost_4", "four PLC cycles in a row never reach the PC",
                  "bridge sensor timeout after two predicted cycles", 0.050, lambda r: _drop_cycles(r, 4),
                  recovery="re-enable"),
        FaultCase("implausible_estimate", "the estimate is finite but absurd (10 m, 1 GPa)",
                  "controller: implausible estimate (latches the bridge)", 0.020,
                  lambda r: _wrap_estimator(r, np.array([[10.0, 0.0, 1e9]] * 3)),
                  lambda r: r._restore_estimator(), "estimator fixed; re-enable"),
        FaultCase("nan_command", "the solver returns NaN", "controller: non-finite command (zero now)", 0.020,
                  lambda r: _wrap_solver(r, _nan_command), lambda r: r._restore_solver(), "re-enable"),
        FaultCase("solver_exception", "the solver raises", "controller: exception (zero now)", 0.020,
                  lambda r: _wrap_solver(r, _raise), lambda r: r._restore_solver(), "re-enable"),
        FaultCase("bridge_clock_back", "the bridge's clock steps back 1 s", "bridge: clock went backwards", 0.020,
                  lambda r: setattr(r, "bridge_clock_offset", -1.0), recovery="re-enable"),
        FaultCase("plc_clock_back", "the PLC's clock steps back 1 s", "none needed: the PLC holds its time", 0.0,
                  lambda r: setattr(r, "plc_clock_offset", -1.0), recovery="-", stops=False),
    ]


def _moving(v: np.ndarray) -> bool:
    return bool(np.any(np.abs(v) > MOVING_A))


def run_case(cfg: Config, case: FaultCase, phase_s: float, kind: str = "anmpc",
             scenario_file: str | None = None) -> PhaseResult:
    """One run of ``case`` with its onset ``phase_s`` into a PLC cycle (module docstring)."""
    rig = Rig(cfg, kind, scenario_file=scenario_file)
    try:
        return _run(rig, case, phase_s)
    except Exception as e:  # a harness or safety-logic crash is a failed row, not a crashed table
        return PhaseResult(phase_s, math.nan, math.nan, False, False, math.nan, "", "",
                           error=f"{type(e).__name__}: {e}")
    finally:
        rig.close()


def _run(rig: Rig, case: FaultCase, phase_s: float) -> PhaseResult:
    rig.enable_at_start = rig.bridge.enable(wait_s=1.0)  # the lifecycle activation
    onset = ONSET_S + phase_s
    rig.run_until(onset - 1e-9)
    before = rig.valves(onset - 0.1, onset)
    if not before or not _moving(before[-1][1]):
        raise RuntimeError(f"the machine is not moving before the onset (bridge: {rig.bridge.output},"
                           f" {rig.bridge.latch.fault})")
    case.inject(rig)
    t_clear = onset + case.observe_s
    rig.run_until(t_clear)
    case.clear(rig)
    t_enable = t_clear + INTERLOCK_S
    rig.run_until(t_enable)
    fault = rig.bridge.latch.fault
    bridge_fault = fault.reason if fault else ""
    plc_faults = ",".join(k for k, v in rig.plc.faults.items() if v)
    scans = rig.valves(onset, t_enable)
    zero_from = None
    for i, (t, v, _) in enumerate(scans):
        if not _moving(v) and all(not _moving(s[1]) for s in scans[i:]):
            zero_from = i
            break
    start = before[-1][2]
    if zero_from is None:
        reaction, moved, stayed = math.inf, float(np.max(np.abs(np.array([s[2] for s in scans]) - start))) * 1e3, False
    else:
        reaction = scans[zero_from][0] - onset
        upto = np.array([s[2] for s in scans[: zero_from + 1]])
        moved = float(np.max(np.abs(upto - start))) * 1e3
        stayed = True
    if not case.stops:
        stopped = any(not _moving(v) for _, v, _ in scans) or bool(bridge_fault) or bool(plc_faults)
        return PhaseResult(phase_s, reaction if stopped else math.nan, 0.0, True, True, 0.0, bridge_fault,
                           plc_faults)
    n_cmd = len(rig.commands)
    ok, _ = rig.enable()
    rig.run_until(t_enable + RECOVER_S)
    after = rig.valves(t_enable, t_enable + RECOVER_S)
    recovered = ok and any(_moving(v) for _, v, _ in after)
    first = [np.max(np.abs(u)) for t, u, reason in rig.commands[n_cmd:] if reason == "ok"][:1]
    return PhaseResult(phase_s, reaction, moved, stayed, recovered, float(first[0]) if first else math.nan,
                       bridge_fault, plc_faults)


def run_matrix(cfg: Config, phases: int = 10, names: list[str] | None = None, kind: str = "anmpc",
               progress: Callable[[str, int, int], None] | None = None,
               scenario_file: str | None = None) -> list[CaseResult]:
    """Every case (or ``names``) at ``phases`` onsets spread over one PLC cycle (the fault-free run once)."""
    out = []
    rate = min(c.current_rate_max for c in cfg.cylinders.values())
    selected = [c for c in cases(cfg) if names is None or c.name in names]
    unknown = set(names or ()) - {c.name for c in cases(cfg)}
    if unknown:
        raise ValueError(f"unknown fault {sorted(unknown)}: allowed {[c.name for c in cases(cfg)]}")
    for case in selected:
        results = []
        n = 1 if case.name == "none" else phases
        for k in range(n):
            phase = cfg.sample_time_s * k / n
            results.append(run_case(cfg, case, phase, kind, scenario_file))
            if progress is not None:
                progress(case.name, k + 1, n)
        out.append(CaseResult(case, results, rate_limit=rate))
    return out
