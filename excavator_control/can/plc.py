"""Simulated PLC: the machine's end of the CAN protocol, around any plant, for SIL tests and vcan.

Each :meth:`PlcSim.tick` is one PLC scan cycle: read all queued PcValveCommand frames (validated with
the same :class:`~excavator_control.can.protocol.RxChecker` rules as the PC side: DLC, CRC over the E2E
data ID, counter, range), run the PLC's own safety checks, read the sensors (``plant.measure()``),
send the four sensor frames with one shared counter value, then drive the valves for one sample
(``plant.step(currents)``): the zero-order hold of a real scan cycle. Time is whatever the caller passes
as ``now`` (a clock that goes backwards is held, not trusted); :func:`run_realtime` drives it from a
monotonic-clock deadline loop. ``tick(now, step=False)`` leaves the valves' sample pending for
:meth:`PlcSim.advance` (the same arithmetic, done later in the period: see :func:`run_realtime`).

The PLC's own safety (independent of the PC's), each a latched fault that zeroes the valves:

* watchdog: no valid command frame for ``watchdog_timeout_s`` -> FaultWatchdog, counted in whole
  scans so that the zero is applied within the timeout (at the last scan before it ends);
* heartbeat: while enabled, the Heartbeat bit must toggle (a new command from the PC's controller)
  within ``heartbeat_timeout_s``: after that many scans without a new command (three by default: two
  late PC cycles are tolerated, three are not; no command drives the valves for more than 30 ms) the
  valves are zeroed -> FaultCommand. The bridge repeating itself does not keep the valves live;
* error rate: more than ``error_max_frames`` invalid command frames within ``error_window_s`` -> FaultCommand;
* E-stop (:attr:`PlcSim.estop`) -> FaultEstop while pressed, Fault mode latched after release;
* restart (:meth:`PlcSim.restart`): back to Init, valves zero.

Latches clear only by a Reset command (Enable = 0, Reset = 1) once the cause has cleared (E-stop
released, commands flowing); the PLC then waits in Standby until commands with Enable = 1 arrive.
Before the first valid command after a start the PLC waits in Init (valves zero, no fault). The valves
go live only on a rising edge of Enable: after a start (or restart) a frame with Enable = 0 must come
first, so a PC still sending Enable = 1 from before the restart does not move the machine.

The plant is injected (duck-typed: ``step(currents_A: ndarray (3,))`` advances Ts, ``measure()``
returns ``.strokes``, ``.p_piston``, ``.p_rod``), so tests can use a stand-in.
"""
from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass
from typing import Any, Callable, Mapping

import can
import numpy as np

from excavator_control.can.protocol import COMMAND_FRAME, FrameRejected, Protocol, RxChecker
from excavator_control.can.safety import ErrorRate
from excavator_control.can.settings import ProtocolSettings
from excavator_control.model.settings import Cylinder
from excavator_control.params.schema import JOINTS

MODE_INIT, MODE_STANDBY, MODE_ACTIVE, MODE_FAULT = range(4)
SATURATION_SLACK = 0.01  # of a signal's range: clipped by more is a sensor fault (FaultSensor)
WD_WAITING, WD_OK, WD_TRIPPED = range(3)


@dataclass(frozen=True)
class PlcOutput:
    """What one scan cycle did: the valve currents applied to the plant and the values sent."""

    now: float
    valves: np.ndarray  # (3,) A, held over the next Ts
    strokes: np.ndarray  # (3,) m, as sent (saturated to the DBC range)
    p_piston: np.ndarray  # (3,) Pa
    p_rod: np.ndarray  # (3,) Pa
    status: dict[str, float]  # logical status signals as sent
    commands: int  # valid command frames processed in this cycle
    sent: int  # frames sent successfully (4 unless the bus failed)


class PlcSim:
    """One simulated PLC on ``bus`` (which the caller owns and closes)."""

    def __init__(self, cylinders: Mapping[str, Cylinder], plant: Any, bus: can.BusABC, *,
                 watchdog_timeout_s: float = 0.05, heartbeat_timeout_s: float = 0.03, ts: float = 0.01,
                 error_max_frames: int = 2, error_window_s: float = 0.5,
                 protocol: Protocol | ProtocolSettings | None = None, writer=None):
        for name, v in (("watchdog_timeout_s", watchdog_timeout_s), ("heartbeat_timeout_s", heartbeat_timeout_s),
                        ("ts", ts), ("error_window_s", error_window_s)):
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} = {v!r} is invalid: allowed > 0")
        self.watchdog_timeout = float(watchdog_timeout_s)
        self.heartbeat_timeout = float(heartbeat_timeout_s)
        self.ts = float(ts)
        # in whole scans (no float edge at the boundary): zero at the scan that would exceed the timeout
        self.watchdog_scans = max(1, int(round(self.watchdog_timeout / self.ts)) - 1)
        self.heartbeat_scans = max(1, int(round(self.heartbeat_timeout / self.ts)))
        self.protocol = Protocol.of(protocol)
        self._checker = RxChecker(self.protocol, [COMMAND_FRAME])
        self._current_max = np.array([cylinders[j].current_max for j in JOINTS])
        self.plant, self.bus, self._writer = plant, bus, writer
        self.errors = ErrorRate(error_max_frames, error_window_s)
        self.estop = False  # set by a test or an operator; forces zero valves like a real E-stop
        self.stats = {"ticks": 0, "rx_commands": 0, "tx_frames": 0, "tx_error": 0, "rx_error": 0, "overruns": 0,
                      "clock_backwards": 0, "resets": 0}
        self.last: PlcOutput | None = None  # the latest scan cycle's output
        self._pending: np.ndarray | None = None  # valve currents of a scan whose plant step is still to run
        self.restart()

    def restart(self) -> None:
        """A PLC reboot: back to Init (valves zero, counters and latches from scratch)."""
        self.wd_state = WD_WAITING
        self.faults: dict[str, bool] = {"watchdog": False, "command": False, "estop": False}
        self.causes: dict[str, str] = {}  # fault -> what latched it (diagnostics)
        self._cmd = np.zeros(3)
        self._enable = False
        self._armed = False  # an Enable = 0 frame seen since the start: the next Enable = 1 is an edge
        self._reset = False
        self._heartbeat: int | None = None
        self._scans_no_valid = 0  # consecutive scans without a valid command frame
        self._scans_no_new = 0  # consecutive scans without a new (heartbeat-toggled) command while enabled
        self._last_valid: float | None = None
        self._last_invalid = -math.inf
        self._now = -math.inf
        self._counter = 0
        self._checker.reset()
        self.errors.reset()

    @property
    def rejected(self) -> dict[str, int]:
        return dict(self._checker.rejected)

    @property
    def watchdog_tripped(self) -> bool:
        return self.faults["watchdog"]

    @property
    def latched(self) -> bool:
        return any(self.faults.values())

    def _receive(self, now: float, rx_timeout: float) -> int:
        """Drain the receive queue; the newest valid command wins. ``rx_timeout`` waits for the first."""
        valid = 0
        new = False
        timeout = rx_timeout
        while True:
            try:
                msg = self.bus.recv(timeout)
            except Exception:  # a driver error: counted; the watchdog acts if it persists
                self.stats["rx_error"] += 1
                break
            if msg is None:
                break
            timeout = 0.0
            if self._writer is not None:
                self._writer.on_message_received(msg)
            if msg.is_error_frame:
                continue
            try:
                d = self._checker.check(msg)
            except FrameRejected as e:
                if e.reason != "unknown_id":  # other nodes' traffic is not a command fault
                    self._last_invalid = now
                    if self.errors.add(now):
                        self._latch("command", f"more than {self.errors.max_bad} invalid command frames in"
                                    f" {self.errors.window_s:g} s (last: {e})")
                continue
            valid += 1
            self._last_valid = now
            self._cmd = np.clip([d.values[f"{j}_current"] for j in JOINTS], -self._current_max, self._current_max)
            self._enable = bool(d.values["enable"])
            if not self._enable:
                self._armed = True
            self._reset = bool(d.values.get("reset", 0))
            hb = int(d.values.get("heartbeat", 0))
            if self._heartbeat is None or hb != self._heartbeat or not self._enable:
                new = True  # a new command (or a disabled PC, which needs no heartbeat); per frame
            self._heartbeat = hb
            if self.wd_state == WD_WAITING:
                self.wd_state = WD_OK
        self.stats["rx_commands"] += valid
        self._scans_no_valid = 0 if valid else self._scans_no_valid + 1
        self._scans_no_new = 0 if new else self._scans_no_new + 1
        return valid

    def _safety(self, now: float) -> None:
        """The PLC's latched checks (module docstring); a Reset clears them once their causes have."""
        if self.wd_state == WD_OK and self._scans_no_valid >= self.watchdog_scans:
            self._latch("watchdog", f"no valid command frame for {self._scans_no_valid} scans")  # zero applied now
        if self._enable and self._scans_no_new >= self.heartbeat_scans:
            self._latch("command", f"heartbeat frozen for {self._scans_no_new} scans while enabled")
        if self.estop:
            self._latch("estop", "E-stop pressed")
        if self._reset and not self._enable and self._scans_no_valid == 0 and not self.estop and self.latched:
            self.faults = dict.fromkeys(self.faults, False)  # the deliberate re-enable
            self.causes = {}
            self.errors.reset()
            self.stats["resets"] += 1

    def _latch(self, fault: str, cause: str) -> None:
        if not self.faults[fault]:
            self.faults[fault] = True
            self.causes[fault] = cause

    def advance(self) -> None:
        """The plant's sample of the last ``tick(step=False)``: Ts under the valve currents it applied."""
        pending, self._pending = self._pending, None
        if pending is not None:
            self.plant.step(pending)

    def tick(self, now: float, rx_timeout: float = 0.0, *, step: bool = True) -> PlcOutput:
        """One scan cycle at time ``now`` [s] (see the module docstring). ``step`` False: the plant's
        step over the coming sample waits for :meth:`advance` (which the next tick runs at the latest)."""
        self.advance()
        self.stats["ticks"] += 1
        if now < self._now:  # a clock that went back: hold the time, trust no timeout less
            self.stats["clock_backwards"] += 1
            now = self._now
        self._now = now
        valid = self._receive(now, rx_timeout)
        self._safety(now)
        age = math.inf if self._last_valid is None else now - self._last_valid
        active = self.wd_state == WD_OK and self._enable and self._armed and not self.latched
        valves = self._cmd.copy() if active else np.zeros(3)
        if self.latched:
            mode = MODE_FAULT
        else:
            mode = {WD_WAITING: MODE_INIT, WD_OK: MODE_ACTIVE if active else MODE_STANDBY}[self.wd_state]
        m = self.plant.measure()
        raw = {
            "strokes": np.asarray(m.strokes, float),
            "piston_pressures": np.asarray(m.p_piston, float),
            "rod_pressures": np.asarray(m.p_rod, float),
        }
        suffix = {"strokes": "stroke", "piston_pressures": "p_piston", "rod_pressures": "p_rod"}
        frames, saturated = {}, False
        for frame, arr in raw.items():
            saturated |= not np.all(np.isfinite(arr))  # a broken sensor reads 0 and raises the fault bit
            values = {f"{j}_{suffix[frame]}": float(x) for j, x in zip(JOINTS, np.nan_to_num(arr, nan=0.0))}
            frames[frame] = self.protocol.clip(frame, values)  # a real sensor saturates, too
            span = {sig.key: sig.range_si[1] - sig.range_si[0] for sig in self.protocol.frames[frame].signals}
            # beyond its range by more than its noise (a gauge reading a hair below 0 is not broken)
            saturated |= any(abs(frames[frame][k] - v) > SATURATION_SLACK * span[k] for k, v in values.items())
        status = {"mode": mode, "fault_watchdog": int(self.faults["watchdog"]),
                  "fault_command": int(self.faults["command"]),
                  "fault_sensor": int(saturated), "fault_estop": int(self.estop),
                  "watchdog_state": WD_TRIPPED if self.faults["watchdog"] else self.wd_state,
                  "valves_enabled": int(active), "command_age": min(age, 0.255)}
        frames["status"] = status
        sent = 0
        for frame, values in frames.items():
            msg = self.protocol.encode(frame, values, self._counter)
            try:
                self.bus.send(msg)
            except Exception:  # a driver error: counted, the cycle goes on (the PC's sensor timeout acts)
                self.stats["tx_error"] += 1
                continue
            sent += 1
            if self._writer is not None:
                msg.timestamp, msg.is_rx = time.time(), False
                self._writer.on_message_received(msg)
        self._counter += 1
        self.stats["tx_frames"] += sent
        self._pending = valves.copy()
        if step:
            self.advance()
        sent_values = (np.array([frames[f][f"{j}_{suffix[f]}"] for j in JOINTS]) for f in suffix)
        self.last = PlcOutput(now, valves, *sent_values, status=status, commands=valid, sent=sent)
        return self.last


def run_realtime(sim: PlcSim, period: float, duration: float | None = None, *,
                 clock: Callable[[], float] = time.monotonic, sleep: Callable[[float], None] = time.sleep,
                 stop: threading.Event | None = None, on_tick: Callable[[PlcOutput], None] | None = None,
                 work_at: float | None = None) -> int:
    """Tick ``sim`` every ``period`` s on absolute deadlines (no drift); returns the ticks run.

    When a tick overruns by more than a period the schedule restarts from now instead of
    bursting ticks to catch up (a PLC scan cycle is never run twice back to back). ``on_tick`` sees
    each cycle's output (a node's rate meter). ``work_at`` (a fraction of the period, SIL): each scan
    sends its frames, and the plant's step (:meth:`PlcSim.advance`) and ``on_tick`` run that far into
    the period instead of right after them. A simulated PLC in the PC's process shares its interpreter
    lock; this way it keeps out of the PC's control cycle, which starts when the frames arrive (a real
    PLC is another computer). The plant's arithmetic is the same either way.
    """
    if work_at is not None and not 0.0 <= work_at < 1.0:
        raise ValueError(f"work_at = {work_at!r} is invalid: allowed 0 <= work_at < 1 (a fraction of the period)")
    stop = stop or threading.Event()
    start = deadline = clock()
    ticks = 0
    while not stop.is_set():
        now = clock()
        if duration is not None and now - start >= duration:
            break
        if now - deadline > period:
            sim.stats["overruns"] += 1
            deadline = now
        scheduled = deadline
        out = sim.tick(now) if work_at is None else sim.tick(now, step=False)
        if work_at is not None:
            delay = scheduled + work_at * period - clock()
            if delay > 0:
                sleep(delay)
            sim.advance()
        if on_tick is not None:
            on_tick(out)
        ticks += 1
        deadline += period
        delay = deadline - clock()
        if delay > 0:
            sleep(delay)
    return ticks
