"""PC side of the PLC link: CAN frames in, coherent plausible samples out; valve commands out — and the
PC's safety gate, so every user of the bridge gets the same rules.

No ROS here: the ``can_bridge`` node wraps :class:`CanBridge`, ticks it every Ts, hands it commands
(:meth:`CanBridge.command`) and publishes its :class:`Sample` s and :meth:`CanBridge.diagnostics`.
With ``on_period``, the receive thread itself calls it every Ts between frames (it waits for a frame
only until the next period is due): the periodic work of the PC (a keep-alive frame, the cycle on a
missing sample) then runs in the thread of the critical path, with no second thread to wake and no
interpreter lock to hand over every cycle. That thread first handles whatever frames are queued, and
after it was itself held off (a stall of the process or of the host, longer than Ts beyond its wait)
it listens for one period before the next ``on_period``, so it does not take its own absence for
the PLC's silence. :meth:`CanBridge.period_overdue` tells a supervisor when that thread is gone or
stuck, so it ticks instead.

Receive path: every frame is validated (DLC, CRC over the E2E data ID and payload, range:
:class:`~excavator_control.can.protocol.RxChecker`), then assembled into PLC cycles
(:class:`~excavator_control.can.assembly.CycleAssembler`: the four frames of one scan, each exactly
once), then checked for plausibility (:class:`~excavator_control.can.safety.Plausibility`) and against
the PLC's own status. Only a complete, plausible cycle becomes a :class:`Sample`.

Command path: the bridge sends zero current with Enable 0 unless it is *enabled* and the last command
is younger than ``command_timeout_s`` and the sensors are fresh (``sensor_timeout_s``). After an
enable, the valves go live only once the command stream runs (``COMMAND_STREAK`` commands in a row
fresh on arrival); from then on a command timeout is a safety stop while the valves are driven. A
command of exactly zero goes out with Enable 0 ("holding_zero"): the PLC's heartbeat check watches a
driven machine, and a late zero command is only zero, not a stop. Any safety stop
latches (:class:`~excavator_control.can.safety.Latch`): a command or sensor timeout after data had
flowed, an implausible sample, a PLC fault bit or Fault mode, a PLC restart (Init after it was up), a
bus error, a sick link (bad frames in a sliding window), the bridge's clock going backwards, or a fault
reported by the controller (:meth:`CanBridge.trip`). The valves then stay at zero until the deliberate
re-enable (:meth:`CanBridge.enable`), which is refused while a cause is present and, when granted,
first sends Reset frames (Enable 0, Reset 1) so the PLC clears its own latches. A refused command (NaN,
inf, wrong shape, bool) means zero current now, not the previous command. No exception from the bus
stops the logic: it is counted, the bus is reopened with backoff (the receive thread never reopens
anything itself: the caller of :meth:`tick` owns the bus lifecycle), and the gate latches.
"""
from __future__ import annotations

import collections
import logging
import math
import os
import threading
import time
import traceback
from dataclasses import dataclass
from typing import Any, Callable, Mapping, Sequence

import can
import numpy as np

from excavator_control.can.assembly import CycleAssembler
from excavator_control.can.protocol import (COMMAND_FRAME, MODES, SENSOR_FRAMES, WATCHDOG_STATES, FrameRejected,
                                            Protocol, RxChecker)
from excavator_control.can.safety import ErrorRate, Latch, Plausibility, PlausibilityLimits
from excavator_control.can.settings import BridgeSettings, ProtocolSettings
from excavator_control.model.hydraulics import load_pressure
from excavator_control.model.settings import Cylinder
from excavator_control.params.files import flatten
from excavator_control.params.schema import JOINTS

log = logging.getLogger(__name__)

CAN_ERR_BUSOFF = 0x40  # SocketCAN error class bit in an error frame's arbitration_id (linux/can/error.h)
RATE_WINDOW_S = 1.0
RX_POLL_S = 0.1  # receive thread wakes at least this often to notice a stop request
RX_BURST = 64  # frames handled back to back before the receive thread looks at its period again
APPLIED_TOLERANCE_S = 1.5e-3  # CommandAge has 1 ms resolution; plus the frame's time on the wire
RESET_FRAMES = 3  # frames with Reset = 1 after a re-enable
RESET_GRACE_S = 0.05  # PLC fault bits are expected to clear within this after the Reset frames
COMMAND_STREAK = 5  # fresh commands in a row before a command timeout is a fault (start-up of a stream)
PEAK_WINDOW_S = 0.05  # the valve + PLC lag over which a sent current still drives the cylinder
PLC_ACTIVE_GRACE_S = 0.03  # the PLC reports its valves live within this after the first Enable = 1 frame
MODE_INIT, MODE_STANDBY, MODE_ACTIVE, MODE_FAULT = range(4)
COUNTED_REJECTS = ("bad_dlc", "bad_crc", "out_of_range", "decode_error")  # a sick link, not another node
STATS = ("rx_frames", "tx_frames", "tx_error", "rx_error", "error_frame", "bus_off", "open_failed", "reopen",
         "command_clipped", "invalid_command", "callback_error", "log_error", "clock_backwards")
_SUFFIX = {"strokes": "stroke", "piston_pressures": "p_piston", "rod_pressures": "p_rod"}


@dataclass(frozen=True)
class PlcStatus:
    """The PLC's own view: mode, fault bits, watchdog (absent optional signals: False / -1 / nan)."""

    mode: int
    fault_watchdog: bool
    fault_command: bool
    fault_sensor: bool
    fault_estop: bool
    watchdog_state: int
    valves_enabled: bool
    command_age: float  # s

    @property
    def mode_name(self) -> str:
        return MODES.get(self.mode, f"mode {self.mode}")

    @property
    def faults(self) -> list[str]:
        return [name for name, bit in (("watchdog", self.fault_watchdog), ("command", self.fault_command),
                                       ("sensor", self.fault_sensor), ("estop", self.fault_estop)) if bit]

    @classmethod
    def from_values(cls, v: Mapping[str, float]) -> "PlcStatus":
        return cls(int(v["mode"]), bool(v["fault_watchdog"]), bool(v.get("fault_command", 0)),
                   bool(v.get("fault_sensor", 0)), bool(v.get("fault_estop", 0)), int(v.get("watchdog_state", -1)),
                   bool(v.get("valves_enabled", 0)), float(v.get("command_age", float("nan"))))


@dataclass(frozen=True)
class Sample:
    """One complete, plausible PLC cycle (the four frames of one scan, one rolling counter)."""

    seq: int  # running number of samples emitted by this bridge
    stamp: float  # bridge clock [s] when the last frame of this cycle arrived
    counter: int  # the PLC's rolling counter of this cycle
    strokes: np.ndarray  # (3,) m, boom/arm/bucket
    p_piston: np.ndarray  # (3,) Pa
    p_rod: np.ndarray  # (3,) Pa
    p_load: np.ndarray  # (3,) Pa, hydraulics.load_pressure
    status: PlcStatus
    lost: int = 0  # PLC cycles lost before this one

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(strokes (3,), load pressures (3,), chamber pressures (6,) boom_piston, boom_rod, ...)."""
        return (np.array(self.strokes, dtype=float), np.array(self.p_load, dtype=float),
                np.column_stack([self.p_piston, self.p_rod]).reshape(-1))


class CanBridge:
    """Owns one python-can bus and the PC's safety gate; see the module docstring for the rules."""

    def __init__(self, settings: BridgeSettings, cylinders: Mapping[str, Cylinder],
                 protocol: ProtocolSettings | Protocol | None = None, *,
                 bus_factory: Callable[[], can.BusABC] | None = None, clock: Callable[[], float] = time.monotonic,
                 on_sample: Callable[[Sample], None] | None = None, logger=None,
                 plausibility: PlausibilityLimits | None = None, ts: float = 0.01,
                 on_period: Callable[[], None] | None = None):
        """``logger``: anything with ``debug``/``info``/``warning``/``error`` taking one message (a ROS
        node's logger, so the messages reach /rosout); default this module's Python logger. ``ts``: the
        PLC cycle (a sample older than 2 Ts is incomplete). ``on_period``: called by the receive thread
        every ``ts`` (module docstring); an exception from it is counted (``callback_error``)."""
        self.settings = settings
        self.log = logger or log
        bus = settings.bus
        self.interface, self.channel, self.bitrate = bus.interface, bus.channel, bus.bitrate
        self.command_timeout = settings.command_timeout_s
        self.sensor_timeout = settings.sensor_timeout_s
        self.backoff_min = settings.reopen_backoff_min_s
        self.backoff_max = settings.reopen_backoff_max_s
        self.log_file = settings.log_file
        self.realtime = "off"  # what the receive thread's scheduling became
        self.protocol = Protocol.of(protocol)
        self._checker = RxChecker(self.protocol, SENSOR_FRAMES, sequence=False)
        self._ts = float(ts)
        self.assembler = CycleAssembler(SENSOR_FRAMES, self.protocol.frames["strokes"].counter_modulus,
                                        self.protocol.max_counter_jump, expire_s=2 * ts)
        self.plausibility = Plausibility(cylinders, plausibility)
        self.errors = ErrorRate(settings.error_max_frames, settings.error_window_s)
        self.latch = Latch()
        self._current_max = np.array([cylinders[j].current_max for j in JOINTS])
        self._area_ratio = np.array([cylinders[j].area_ratio for j in JOINTS])
        self._factory = bus_factory or (lambda: can.Bus(interface=self.interface, channel=self.channel,
                                                        bitrate=self.bitrate))
        self._clock = clock
        self._on_sample = on_sample
        self._on_period = on_period
        self.period_at = -math.inf  # bridge clock of the last on_period call (the receive thread's pulse)

        self._cond = threading.Condition()  # guards everything below that the receive thread touches
        self.stats = dict.fromkeys(STATS, 0)
        self._gen = 0  # bus generation: frames/errors from a closed bus's thread are ignored
        self._rx_error: BaseException | None = None
        self._rx_count = 0
        self._last_sample_time: float | None = None
        self._times = {k: collections.deque(maxlen=1024) for k in ("frame", "sample")}
        self._samples: collections.deque[Sample] = collections.deque(maxlen=1024)
        self._latest: Sample | None = None
        self._seq = 0
        self._plc_was_up = False
        self._applied_prev = np.zeros(3)  # what the PLC drove over the interval the next sample ends
        self._last_clock = -math.inf

        self._bus: can.BusABC | None = None
        self._rx_stop: threading.Event | None = None
        self._rx_thread: threading.Thread | None = None
        self._opened_at: float | None = None
        self._reopen_at = float("-inf")
        self._backoff = self.backoff_min
        self.last_error = ""
        self.enabled = False  # the deliberate enable (activate, ~/enable) and no fault since
        self._armed_until = -math.inf  # enable() waiting for the causes to clear (activation)
        self._reset_left = 0
        self._reset_done_at = -math.inf
        self._cmd: tuple[np.ndarray, float, int] | None = None  # currents A, time, seq
        self._cmd_seq = 0
        self._streak = 0  # consecutive commands fresh on arrival since the enable
        self._stream_up = False  # COMMAND_STREAK of them seen: from now on a command timeout is a stop
        self._sent_seq = -1
        self._sent: collections.deque[tuple[float, np.ndarray]] = collections.deque(maxlen=32)  # (time, currents)
        self._heartbeat = 0
        self._tx_counter = 0
        self.output = "disabled"  # why the last frame carried what it carried
        self._urgent = False
        self._active_since: float | None = None  # first frame with Enable = 1 of this active period
        self.last_sent_at = -math.inf  # bridge clock of the last frame sent (the node's keep-alive)
        self._closed = False
        self._tx_lock = threading.Lock()
        self._log_lock = threading.Lock()
        self._writer = can.Logger(self.log_file) if self.log_file else None

    # -- lifecycle ------------------------------------------------------------------------------
    def start(self, now: float | None = None) -> bool:
        """Try to open the bus now; on failure :meth:`tick` retries with backoff. True if open."""
        self._closed = False
        return self._open(self._now(now))

    def close(self) -> None:
        """Close the bus for good (tick no longer reopens it), join the receive thread, flush the log."""
        self._closed = True
        thread = self._rx_thread
        self._close()
        if thread is not None and thread is not threading.current_thread():
            thread.join(2 * RX_POLL_S + 1.0)
        with self._log_lock:
            if self._writer is not None:
                self._writer.stop()
                self._writer = None

    def __enter__(self) -> "CanBridge":
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def bus_up(self) -> bool:
        return self._bus is not None

    def clock(self) -> float:
        """The bridge's clock [s] (monotonic on the machine)."""
        return self._clock()

    def _now(self, now: float | None) -> float:
        return self._clock() if now is None else now

    def _open(self, now: float) -> bool:
        if self._bus is not None:
            return True
        try:
            bus = self._factory()
        except Exception as e:  # missing interface/channel, driver errors: never let it escape
            self._count("open_failed")
            self._schedule_reopen(now, f"open failed: {type(e).__name__}: {e}")
            return False
        with self._cond:
            self._gen += 1
            self._rx_error = None
            self.assembler.reset()  # the PLC's counters continue from anywhere
            self.plausibility.reset()
            self._applied_prev = np.zeros(3)
            self._last_sample_time = None  # commands stay zero until data is fresh
            gen = self._gen
        if self._opened_at is not None:
            self._count("reopen")
        self._bus, self._opened_at = bus, now
        self._rx_stop = threading.Event()
        self._rx_thread = threading.Thread(target=self._rx_loop, args=(bus, self._rx_stop, gen),
                                           name=f"can_bridge rx {self.channel}", daemon=True)
        self._rx_thread.start()
        return True

    def _close(self) -> None:
        bus, self._bus = self._bus, None
        with self._cond:
            self._gen += 1  # whatever the old thread still delivers is ignored
        if self._rx_stop is not None:
            self._rx_stop.set()
        self._rx_thread = None
        if bus is not None:
            try:
                bus.shutdown()
            except Exception as e:  # a broken bus may fail to close; it is dropped either way
                self.log.debug(f"bus shutdown failed: {e}")

    def _schedule_reopen(self, now: float, error: str) -> None:
        self.last_error = error
        self._reopen_at = now + self._backoff
        self.log.warning(f"CAN {self.interface}/{self.channel}: {error}; reopening in {self._backoff:.3g} s")
        self._backoff = min(2.0 * self._backoff, self.backoff_max)

    def _count(self, key: str) -> None:
        with self._cond:  # the receive thread increments other keys of the same dict
            self.stats[key] += 1

    def _fail(self, kind: str, error: BaseException, now: float) -> None:
        self._count(kind)
        self._close()
        self.trip(f"bus:{kind}", f"{type(error).__name__}: {error}", now)
        self._schedule_reopen(now, f"{kind}: {error}")

    # -- the safety gate -------------------------------------------------------------------------
    def trip(self, reason: str, detail: str, now: float | None = None) -> None:
        """A safety stop: zero current, Enable 0, latched until :meth:`enable` (any thread)."""
        now = self._now(now)
        was = self.latch.latched
        self.latch.trip(reason, detail, now)
        self.enabled = False
        self._armed_until = -math.inf
        if not was:
            self._urgent = True  # the receive path sends the zero frame at once, not at the next tick
            self.log.error(f"safety stop: {reason}: {detail} (zero current until re-enabled)")

    def stop_reason(self) -> str | None:
        """Why no command can reach the valves now (the latched fault, or not enabled), else None."""
        fault = self.latch.fault
        if fault is not None:
            return f"safety stop: {fault.reason}"
        return None if self.enabled else "not enabled"

    def causes(self, now: float | None = None) -> list[str]:
        """What would keep the machine stopped right now (empty: it may be enabled)."""
        now = self._now(now)
        out = []
        if self._closed or self._bus is None:
            out.append("CAN bus down")
        if not self._sensors_fresh(now):
            out.append("no fresh plausible sensor data from the PLC")
        latest = self._latest
        if latest is not None:
            st = latest.status
            if st.fault_estop:
                out.append("E-stop pressed")
            if st.fault_sensor:
                out.append("the PLC reports a sensor fault")
        return out

    def enable(self, now: float | None = None, wait_s: float = 0.0) -> tuple[bool, str]:
        """The deliberate (re-)enable: clears the latch and resets the PLC's latches once no cause is
        present. ``wait_s`` > 0 arms it instead of refusing: it completes at the first tick within that
        time at which the causes have cleared (lifecycle activation while the first data arrives)."""
        now = self._now(now)
        causes = self.causes(now)
        if causes and wait_s > 0:
            self._armed_until = now + wait_s
            return False, "armed: enables once " + "; ".join(causes) + " clears"
        done, message = self.latch.clear(causes)
        if done:
            self.enabled = True
            self._armed_until = -math.inf
            self._reset_left = RESET_FRAMES
            self.errors.reset()
            self.plausibility.reset()
            self._applied_prev = np.zeros(3)
            self._cmd = None  # only a command given after the enable moves the machine
            self._streak, self._stream_up = 0, False
            self.log.info(f"CAN bridge {message}")
        return done, message

    def disable(self) -> None:
        """A deliberate stop (deactivate): zero current, Enable 0; not a fault."""
        self.enabled = False
        self._armed_until = -math.inf
        self._cmd = None

    # -- receive path (receive thread) ----------------------------------------------------------
    def _rx_loop(self, bus: can.BusABC, stop: threading.Event, gen: int) -> None:
        """Own thread rather than can.Notifier: Notifier keeps calling recv() on a failed bus in a
        tight loop; here the thread reports the error once and ends, and tick() reopens."""
        self._set_priority()
        due = self._clock() + self._ts
        while not stop.is_set():
            try:
                timeout = RX_POLL_S if self._on_period is None else min(RX_POLL_S, max(0.0, due - self._clock()))
                waited = self._clock()
                msg, n = bus.recv(timeout), 0
                if self._clock() - waited > timeout + self._ts:  # this thread was held off (a stall of the
                    due = max(due, self._clock() + self._ts)  # process or the host): listen for one period
                while msg is not None:  # before judging the PLC's silence (the PLC's own watchdog holds)
                    self._handle(msg, gen)  # what is queued first: a late thread must not run the cycle on
                    # the prediction for a sample that waits in its queue
                    n += 1
                    msg = bus.recv(0.0) if n < RX_BURST and not stop.is_set() else None
                now = self._clock()
                if self._on_period is not None and now >= due:
                    due += self._ts
                    if due <= now:  # a stall of more than a period: once now, then every Ts from here
                        due = now + self._ts
                    self._period(now)
            except Exception as e:  # a driver error (CanError, OSError, ...) ends this bus's life;
                with self._cond:  # so does a bug here: reported, never a silently dead receiver
                    if gen == self._gen and self._rx_error is None:
                        self._rx_error = e
                return

    def _period(self, now: float) -> None:
        self.period_at = now
        try:
            self._on_period()
        except Exception:  # a consumer's bug must not stop the receive path; the supervisor's tick holds
            self._count("callback_error")
            self.log.error(f"on_period callback failed: {traceback.format_exc()}")

    def rx_alive(self) -> bool:
        thread = self._rx_thread
        return thread is not None and thread.is_alive()

    def period_overdue(self, now: float | None = None, periods: float = 10.0) -> bool:
        """True when ``on_period`` is set but has not run for ``periods`` x Ts: the receive thread is gone
        (bus down, or never opened) or stuck — whoever supervises the bridge then ticks it. A second line:
        the PLC zeroes the valves after three scans without a new command; a shorter grace would have the
        supervisor judge the sensors while the receive thread, back from a stall, has not yet read them."""
        if self._on_period is None:
            return True
        return not self.rx_alive() or self._now(now) - self.period_at > periods * self._ts

    def _set_priority(self) -> None:
        """SCHED_FIFO for this (receive) thread if configured; refused -> a warning, never a failure."""
        prio = self.settings.realtime_priority
        if prio <= 0 or not hasattr(os, "sched_setscheduler"):
            return
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))
            self.realtime = f"SCHED_FIFO {prio}"
        except OSError as e:
            self.realtime = f"refused: {e}"
            self.log.warning(f"realtime_priority {prio} not applied ({e}): the receive thread runs at normal"
                             f" priority; allow it with `ulimit -r {prio}` or CAP_SYS_NICE")

    def on_message(self, msg: can.Message) -> None:
        """Process one received frame as the receive thread does (for frames from elsewhere, tests)."""
        self._handle(msg, None)

    def _handle(self, msg: can.Message, gen: int | None) -> None:
        now = self._clock()
        self._log(msg)
        sample = None
        with self._cond:
            if gen is not None and gen != self._gen:
                return
            self.stats["rx_frames"] += 1
            self._rx_count += 1
            self._times["frame"].append(now)
            if msg.is_error_frame:
                self.stats["error_frame"] += 1
                if msg.arbitration_id & CAN_ERR_BUSOFF:
                    self.stats["bus_off"] += 1
                    if self._rx_error is None:
                        self._rx_error = can.CanOperationError("bus-off (error frame)")
            else:
                try:
                    d = self._checker.check(msg)
                except FrameRejected as e:
                    if e.reason in COUNTED_REJECTS and self.errors.add(now):
                        self.trip("link_errors", f"more than {self.errors.max_bad} bad frames within"
                                  f" {self.errors.window_s:g} s (last: {e})", now)
                else:
                    cycle = self.assembler.add(d.frame, d.counter, d.values, now)
                    if cycle is not None:
                        sample = self._sample_of(cycle, now)
            self._cond.notify_all()
        if self._urgent and self._bus is not None and not self._closed:
            self.tick()  # a stop found in this frame: the zero goes out now (within this PLC cycle)
        if sample is not None and self._on_sample is not None:
            try:
                self._on_sample(sample)
            except Exception:  # a consumer's bug must not stop the receive path
                self._count("callback_error")
                self.log.error(f"on_sample callback failed: {traceback.format_exc()}")

    def _sample_of(self, cycle, now: float) -> Sample | None:
        """A complete cycle -> a Sample if plausible and the PLC reports no fault (else a latched stop)."""
        parts = cycle.parts
        arrays = {k: np.array([parts[k][f"{j}_{s}"] for j in JOINTS]) for k, s in _SUFFIX.items()}
        status = PlcStatus.from_values(parts["status"])
        pl = load_pressure(arrays["piston_pressures"], arrays["rod_pressures"], self._area_ratio)
        self._plc_gate(status, now)  # the PLC's own report first: it names the cause best
        driven, self._applied_prev = self._applied_prev, self._reported(status, now)
        fault = self.plausibility.check(now, arrays["strokes"], arrays["piston_pressures"],
                                        arrays["rod_pressures"], pl, driven, self._applied_peak(now),
                                        min_dt=(cycle.lost + 1) * self._ts)  # the PLC's cycles, not arrival
        if fault is not None:
            self.trip(*fault, now)
            return None
        for a in (*arrays.values(), pl):
            a.flags.writeable = False
        self._seq += 1
        s = Sample(self._seq, now, cycle.counter, arrays["strokes"], arrays["piston_pressures"],
                   arrays["rod_pressures"], pl, status, cycle.lost)
        self._last_sample_time = now
        self._samples.append(s)
        self._latest = s
        self._times["sample"].append(now)
        if self._opened_at is not None and now >= self._opened_at:
            self._backoff = self.backoff_min  # data flows both ways again: forget past failures
        return s

    def _plc_gate(self, st: PlcStatus, now: float) -> None:
        """The PC obeys the PLC: a fault bit or Fault mode stops; so does Init after the PLC was up."""
        resetting = now - self._reset_done_at < RESET_GRACE_S or self._reset_left > 0
        if st.mode in (MODE_STANDBY, MODE_ACTIVE):
            self._plc_was_up = True
        if resetting:
            return
        if st.fault_estop:
            self.trip("plc_fault:estop", "the PLC reports its E-stop", now)
        elif st.faults:
            self.trip(f"plc_fault:{st.faults[0]}", f"the PLC reports faults {st.faults}", now)
        elif st.mode == MODE_FAULT:
            self.trip("plc_fault:mode", "the PLC is in Fault mode", now)
        elif st.mode == MODE_INIT and self._plc_was_up and self.enabled:
            self.trip("plc_restart", "the PLC is back in Init: it restarted", now)
        elif (st.mode != MODE_ACTIVE and self.output == "active" and self._active_since is not None
              and now - self._active_since > PLC_ACTIVE_GRACE_S):
            self.trip("plc_inactive", f"the PLC is not driving the valves (mode {st.mode_name}) while the bridge"
                      " commands them", now)

    def _reported(self, st: PlcStatus, stamp: float) -> np.ndarray:
        """What the PLC drives from the scan that sent this status on (its CommandAge report); without
        the report, the newest frame sent (an upper bound of the motion to expect)."""
        applied = self._applied_report(st, stamp)
        if applied is not None:
            return applied
        return self._sent[-1][1] if self._sent else np.zeros(3)

    def _applied_peak(self, now: float) -> np.ndarray:
        """Largest |current| sent within the last PEAK_WINDOW_S (what may still be moving the cylinders)."""
        recent = [np.abs(c) for t, c in self._sent if now - t <= PEAK_WINDOW_S]
        return np.max(recent, axis=0) if recent else np.zeros(3)

    # -- consumers --------------------------------------------------------------------------------
    def latest(self) -> Sample | None:
        with self._cond:
            return self._latest

    def get_sample(self, timeout: float | None = None) -> Sample | None:
        """Oldest not yet fetched sample (queue of 1024, oldest dropped), waiting up to ``timeout``."""
        with self._cond:
            if not self._cond.wait_for(lambda: self._samples, timeout):
                return None
            return self._samples.popleft()

    @property
    def rx_count(self) -> int:
        return self._rx_count

    def wait_rx(self, count: int, timeout: float) -> bool:
        """Wait until ``count`` frames (valid or not) have been processed in total."""
        with self._cond:
            return self._cond.wait_for(lambda: self._rx_count >= count, timeout)

    @property
    def rejected(self) -> dict[str, int]:
        with self._cond:
            return {**self._checker.rejected, **{f"cycle_{k}": v for k, v in self.assembler.counts.items()
                                                 if k not in ("cycles", "lost_cycles")}}

    # -- command path (owner's thread) ----------------------------------------------------------
    def command(self, currents_A: Sequence[float], now: float | None = None) -> None:
        """Set the valve currents [A] (boom, arm, bucket) that :meth:`tick` sends until they age out.

        A refused command (not 3 finite numbers; bools are not currents) raises ValueError *and* means
        zero current from now on: never the previous command."""
        try:
            arr = np.asarray(currents_A)
        except (ValueError, TypeError):  # ragged: not an array at all
            arr = np.asarray([], dtype=object)
        bad = arr.dtype == bool or arr.dtype.kind not in "iuf" or arr.shape != (3,)
        u = arr.astype(float) if not bad else np.zeros(0)
        if bad or not np.all(np.isfinite(u)):
            self._count("invalid_command")
            self._streak = 0
            self._cmd_seq += 1
            self._cmd = (np.zeros(3), self._now(now), self._cmd_seq)
            raise ValueError(f"valve command must be 3 finite currents [A], got {currents_A!r}: zero current sent")
        clipped = np.clip(u, -self._current_max, self._current_max)
        if not np.array_equal(clipped, u):
            self._count("command_clipped")
        t = self._now(now)
        fresh = 0.0 <= self._clock() - t <= self.command_timeout
        self._streak = self._streak + 1 if fresh else 0
        self._stream_up |= self._streak >= COMMAND_STREAK
        self._cmd_seq += 1
        self._cmd = (clipped, t, self._cmd_seq)

    def _sensors_fresh(self, now: float) -> bool:
        t = self._last_sample_time
        return t is not None and 0.0 <= now - t <= self.sensor_timeout

    def _decide(self, now: float) -> tuple[str, np.ndarray]:
        """Why this frame carries what it carries, and the currents it carries."""
        if self._armed_until >= now:
            self.enable(now)  # the activation's enable, waiting for its causes to clear
        if self.latch.latched:
            return "latched", np.zeros(3)
        if not self.enabled:
            return "disabled", np.zeros(3)
        if self._reset_left > 0:
            return "resetting", np.zeros(3)
        fresh = self._sensors_fresh(now)
        if not fresh:
            self.trip("sensor_timeout", f"no plausible PLC sample for {self.sensor_timeout * 1e3:g} ms", now)
            return "latched", np.zeros(3)
        cmd = self._cmd
        if cmd is None:
            return "no_command", np.zeros(3)
        if not self._stream_up:  # the stream is starting after the enable: zero, Enable 0, no stop yet
            return "commands_not_steady", np.zeros(3)
        zero = not np.any(cmd[0])
        if not 0.0 <= now - cmd[1] <= self.command_timeout:
            if zero:  # late, but nothing was moving: zero, Enable 0 (the stop is for a driven machine)
                return "command_late", np.zeros(3)
            self.trip("command_timeout", f"no valve command for {self.command_timeout * 1e3:g} ms", now)
            return "latched", np.zeros(3)
        if zero:  # nothing to drive: Enable 0, so the PLC's heartbeat check only watches a driven machine
            return "holding_zero", np.zeros(3)
        if cmd[2] != self._sent_seq:
            self._heartbeat ^= 1  # a new command: the PLC sees the PC's controller alive
            self._sent_seq = cmd[2]
        return "active", cmd[0]

    def tick(self, now: float | None = None) -> can.Message | None:
        """Send this period's command frame (module docstring); reopen a failed bus. Never raises.

        The Heartbeat bit toggles only when the frame carries a command newer than the last one sent,
        so the PLC can tell a live controller from the bridge repeating itself. Returns the frame sent,
        or None when the bus is down.
        """
        with self._tx_lock:  # the timer and the one-process cycle both send
            now = self._now(now)
            try:
                return self._tick(now)
            except Exception as e:  # whatever goes wrong, the gate latches and the PLC's watchdog acts
                self._count("tx_error")
                self.trip("bridge_error", f"{type(e).__name__}: {e}", now)
                self.output = "latched"
                return None

    def _tick(self, now: float) -> can.Message | None:
        if now < self._last_clock:
            self._count("clock_backwards")
            self.trip("clock_backwards", f"the bridge's clock went back {(self._last_clock - now) * 1e3:.1f} ms", now)
        self._last_clock = now  # latched if it went back; from here on the new time base counts
        if self._closed:
            self.output = "closed"
            return None
        if self._bus is None and (now < self._reopen_at or not self._open(now)):
            self.output = "bus_down"
            return None
        with self._cond:
            rx_error = self._rx_error
        if rx_error is not None:
            self._fail("rx_error", rx_error, now)
            self.output = "bus_down"
            return None
        self.output, currents = self._decide(now)
        self._urgent = False  # this frame carries whatever the gate decided, stops included
        active = self.output == "active"
        if not active:
            self._active_since = None
        elif self._active_since is None:
            self._active_since = now
        reset = self.output == "resetting"
        values = {f"{j}_current": float(c) for j, c in zip(JOINTS, currents)}
        values.update(enable=int(active), heartbeat=self._heartbeat, reset=int(reset))
        msg = self.protocol.encode(COMMAND_FRAME, values, self._tx_counter)
        try:
            self._bus.send(msg)
        except Exception as e:  # CanError, OSError, or a driver's RuntimeError: the bus is reopened
            self._fail("tx_error", e, now)
            self.output = "bus_down"
            return None
        if reset:
            self._reset_left -= 1
            self._reset_done_at = now
        self._tx_counter += 1
        self.last_sent_at = now
        self._count("tx_frames")
        self._sent.append((now, currents.copy()))
        msg.timestamp, msg.is_rx = time.time(), False
        self._log(msg)
        return msg

    def applied_at(self, sample: Sample) -> np.ndarray | None:
        """The valve currents [A] the PLC drives from the scan that sent ``sample`` on, from its own report:
        the newest frame this bridge sent before (arrival - CommandAge); zero when the PLC reports its
        valves disabled. None when the PLC sends no CommandAge (a DBC without it): unknown."""
        return self._applied_report(sample.status, sample.stamp)

    def _applied_report(self, st: PlcStatus | None, stamp: float) -> np.ndarray | None:
        if st is None or not math.isfinite(st.command_age):
            return None
        if not st.valves_enabled:
            return np.zeros(3)
        target = stamp - st.command_age + APPLIED_TOLERANCE_S
        for t, currents in reversed(self._sent):
            if t <= target:
                return currents
        return None

    def _log(self, msg: can.Message) -> None:
        if self._writer is not None:
            with self._log_lock:
                try:
                    if self._writer is not None:
                        self._writer.on_message_received(msg)
                except Exception as e:  # a full disk must not take the control link down with it
                    self._count("log_error")
                    self.last_error = f"log: {e}"

    # -- reporting --------------------------------------------------------------------------------
    def health(self, now: float | None = None) -> dict[str, Any]:
        """Bus-level state: is the link usable, and what went wrong how often."""
        now = self._now(now)
        with self._cond:
            stats = dict(self.stats)
            rx_error = self._rx_error
        fault = self.latch.fault
        return {
            "ok": self._bus is not None and rx_error is None and self._sensors_fresh(now) and fault is None,
            "bus_up": self._bus is not None,
            "output": self.output,
            "enabled": self.enabled,
            "fault": f"{fault.reason}: {fault.detail}" if fault else "",
            "last_error": self.last_error,
            "next_reopen_in_s": max(0.0, self._reopen_at - now) if self._bus is None else 0.0,
            "backoff_s": self._backoff,
            **{k: stats[k] for k in ("tx_error", "rx_error", "error_frame", "bus_off", "open_failed", "reopen")},
        }

    def diagnostics(self, now: float | None = None) -> dict[str, Any]:
        """Flat ``{"group.key": value}`` for a DiagnosticStatus: rates over the last second, ages,
        rejects by reason, faults by kind, bus health and the PLC's status."""
        now = self._now(now)
        with self._cond:
            rates = {k: sum(1 for t in q if now - RATE_WINDOW_S < t <= now) / RATE_WINDOW_S
                     for k, q in self._times.items()}
            latest = self._latest
            stats = dict(self.stats)
        ages = {"sample": now - latest.stamp if latest else float("inf"),
                "command": now - self._cmd[1] if self._cmd else float("inf")}
        status = latest.status if latest else None
        return flatten({
            "health": self.health(now),
            "rate_hz": rates,
            "age_s": ages,
            "rejected": self.rejected,
            "faults": dict(self.latch.counts),
            "plausibility": dict(self.plausibility.counts),
            "counters": {**stats, "lost_cycles": self.assembler.counts["lost_cycles"]},
            "plc": {"mode": status.mode_name if status else "unknown",
                    "watchdog": WATCHDOG_STATES.get(status.watchdog_state, "unknown") if status else "unknown",
                    "faults": ",".join(status.faults) if status else "",
                    "command_age_s": status.command_age if status else float("nan")},
        })
