"""``excite``: the identification experiment on the machine (lifecycle node around ExcitationLoop, paper §2.4).

Event-driven: each /excavator/cylinder_states (the measurement itself: the EKF's estimate runs the
configured model, the one being identified) runs one tick of
:class:`~excavator_control.identification.excitation.ExcitationLoop` (the signal on ``joint`` over a slow
stroke-holding loop, the others holding) and publishes, stamped with the measurement's stamp and in this
order, /excavator/valve_command (JointState, effort = currents [A]) and, from the start of the run to
``tail_s`` after its end, /excavator/reference (position = the held strokes, velocity 0): the bag reader
pairs them by that stamp. /excavator/controller_status carries the tick's reason as the controller's
(:func:`~excavator_control.identification.excitation.controller_reason`), so the bridge latches its
safety stop on the same faults (stale or non-finite data, an exception, a non-finite command). A
watchdog timer (every Ts) only zeroes: without measurements for ``measurement_timeout_s`` it ticks the
loop, whose fail-safe sends zero current.

Lifecycle: configure builds the experiment from the ``excite`` parameters (refused with the reason);
activate arms it — refused while another node publishes /excavator/valve_command (the MPC never runs
with the experiment) — and the signal starts ``start_delay_s`` after /excavator/safety says commands
pass; deactivate stops the run and publishes zero current. A run ends latched: the signal finished
(``done``), a stroke in the guard band or |P_L| near its limit, a safety stop of the bridge (also
while armed: restarting after a fault is deliberate), the bridge no longer passing commands, another
commander appearing (checked every 0.5 s), deactivate; zero current from then on, the reason logged.
With ``exit_when_done`` the process exits ``tail_s`` after the end (0 done, else 1): the identify launch
then shuts down and its bag closes. Every parameter applies at the next configure.
"""
from __future__ import annotations

import gc
import threading
import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from excavator_control.control.loop import REASONS as CONTROLLER_REASONS
from excavator_control.control.reference import NS, age_s
from excavator_control.identification.excitation import (REASONS, ExcitationLoop, controller_reason,
                                                         experiment_from_params)
from excavator_control.identification.signals import MA
from excavator_control.interfaces import messages as m
from excavator_control.interfaces import topics as tp
from excavator_control.params.schema import JOINTS, ConfigError
from excavator_control.ros.commander import CommanderTopics
from excavator_control.ros.diagnostics import Diagnostics
from excavator_control.ros.experiment import RunEnd, health, node_path, other_commanders
from excavator_control.ros.health import RateMeter
from excavator_control.ros.params import NodeParameters
from excavator_control.ros.qos import NEWEST, NoQosEventHandlers, subscriber_qos
from excavator_control.ros.runtime import Clocks, guard_lifecycle, run, setup_or_destroy, warm_up

INTERLOCK_S = 0.5  # how often the graph is checked for another valve commander
STATUS_EXTRA = ("excitation_reason", "t_s", "index", "excitation_a", "stamp_sec", "stamp_nsec")


class ExciteNode(NoQosEventHandlers, LifecycleNode):
    def __init__(self, name: str = "excite", *, subscribe: bool = True, **kwargs):
        """``subscribe`` False: the one-process identify stack hands samples and the bridge's state over by
        :meth:`tick` and :meth:`inhibit` (no cylinder-states or safety subscription)."""
        super().__init__(name, **kwargs)
        guard_lifecycle(self)
        self._subscribe = subscribe
        setup_or_destroy(self, self._setup)

    def _setup(self) -> None:
        self.clocks = Clocks(self)
        self.params = NodeParameters(self, "excite", validator=self._validate)
        self.lock = threading.RLock()
        self.loop: ExcitationLoop | None = None
        self.end = RunEnd(self.params["tail_s"])
        self.exit_code = 0
        self._subs: list = []
        self._excite_timers: list = []
        self._last_meas_mono = 0
        self._last_tick_mono = 0
        self._solve_ms = 0.0
        self.topics = CommanderTopics(self, STATUS_EXTRA)
        self.cmd_rate, self.meas_rate = RateMeter(), RateMeter()
        self.diag = Diagnostics(self)
        self.diag.add("excite", self._diagnostics)

    @property
    def active(self) -> bool:
        return self.topics.active

    # -- lifecycle ------------------------------------------------------------------------------
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        cfg = self.params.config
        try:
            settings, signal = experiment_from_params(cfg.model, self.params.values)
            loop = ExcitationLoop(cfg.model, settings, signal)
        except (ConfigError, ValueError) as e:
            self.get_logger().error(f"configure refused: {e}")
            return TransitionCallbackReturn.FAILURE
        # first use of a type costs ~45 ms under the GIL: in the one-process stack, the receive thread's
        warm_up(JointState, Float64MultiArray, DiagnosticStatus)
        with self.lock:
            self.loop = loop
            self.end = RunEnd(self.params["tail_s"])
        # the newest measurement only: a backlog would command from old samples (the bag then has a gap)
        self._subs = [
            self.create_subscription(JointState, tp.CYLINDER_STATES, self._on_states, NEWEST),
            self.create_subscription(DiagnosticStatus, tp.SAFETY, self._on_safety, subscriber_qos(tp.SAFETY)),
        ] if self._subscribe else []
        self._excite_timers = [self.create_timer(cfg.sample_time_s, self._watchdog),
                               self.create_timer(INTERLOCK_S, self._interlock)]
        amp = getattr(signal, "amplitude", None) or getattr(signal, "peak", None)
        self.get_logger().info(
            f"configured: {self.params['signal']} on {settings.joint}, {signal.duration_s:.1f} s"
            + (f", amplitude {amp / MA:.1f} mA" if amp else "") + f", guard band {settings.guard_band_fraction:.0%}")
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        others = self.other_commanders()
        if others:
            self.get_logger().error(
                f"activate refused: {', '.join(others)} publish(es) {tp.VALVE_COMMAND}; the experiment never runs"
                " with the MPC or another commander: stop that node first")
            return TransitionCallbackReturn.FAILURE
        try:
            with self.lock:
                self.loop.arm(self.params["start_delay_s"])
                self.end.reset()
        except ConfigError as e:
            self.get_logger().error(f"activate refused: {e}")
            return TransitionCallbackReturn.FAILURE
        self.get_logger().info(f"armed: the signal starts {self.params['start_delay_s']:g} s after the bridge"
                               " passes commands")
        return super().on_activate(state)

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        with self.lock:
            if self.loop is not None:
                self.loop.stop("stopped", "deactivated")
        self._publish_zero()
        self.get_logger().info("inactive: zero current published, the run is over")
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._teardown()
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        if self.active:
            self._publish_zero()
        self._teardown()
        return TransitionCallbackReturn.SUCCESS

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._publish_zero()
        return TransitionCallbackReturn.SUCCESS

    def close(self) -> None:
        """Process exit (Ctrl-C): a last zero command if we were commanding."""
        if self.active:
            try:
                self._publish_zero()
            except Exception:  # the context may be gone already
                pass

    def _teardown(self) -> None:
        for t in self._excite_timers:
            self.destroy_timer(t)
        for s in self._subs:
            self.destroy_subscription(s)
        self._excite_timers, self._subs = [], []
        with self.lock:
            self.loop = None

    # -- inputs ---------------------------------------------------------------------------------
    def _on_states(self, msg: JointState) -> None:
        try:
            y, _, p = m.joint_state_arrays(msg, JOINTS)
        except ValueError as e:
            self.get_logger().warning(f"cylinder states ignored: {e}", throttle_duration_sec=5.0)
            return
        stamp = m.header_stamp_ns(msg)
        out = self.tick(y, p if p is not None else np.full(len(JOINTS), np.nan), self.clocks.to_mono(stamp))
        if out is not None:
            self.publish(out, stamp)

    def _on_safety(self, msg: DiagnosticStatus) -> None:
        level = msg.level[0] if isinstance(msg.level, (bytes, bytearray)) else int(msg.level)
        self.inhibit(None if level == 0 else (msg.message or "not enabled"), fault=level >= 2)

    def inhibit(self, reason: str | None, fault: bool = False) -> None:
        """The bridge's state (/excavator/safety, or the one-process stack's direct call): why no command
        passes (``fault``: a safety stop), or None (:meth:`ExcitationLoop.inhibit`)."""
        with self.lock:
            if self.loop is None:
                return
            before = self.loop.state
            self.loop.inhibit(reason, fault=fault)
            ended = before in ("armed", "running") and self.loop.state == "stopped"
        if ended:
            self.get_logger().error(f"the bridge stopped passing commands ({reason}): the experiment is over")

    def tick(self, strokes, load_pressures, stamp_mono_ns: int):
        """One measurement (taken at ``stamp_mono_ns``, monotonic) through the loop: the output to send and
        publish, or None when not commanding (also the one-process stack's entry)."""
        self.meas_rate.add(time.monotonic())
        self._last_meas_mono = self.clocks.mono_ns()
        with self.lock:
            if self.loop is None:
                return None
            self.loop.set_measurement(strokes, load_pressures, stamp_mono_ns)
            return self._step(self.clocks.mono_ns())

    def publish(self, out, stamp_ns: int) -> None:
        """What a measured tick commanded, stamped ``stamp_ns`` (ROS time of the measurement)."""
        self._publish(out, stamp_ns, measured=True)

    def other_commanders(self) -> list[str]:
        pubs = [(i.node_namespace, i.node_name) for i in self.get_publishers_info_by_topic(tp.VALVE_COMMAND)]
        return other_commanders(pubs, node_path(self.get_namespace(), self.get_name()))

    def _interlock(self) -> None:
        """Another valve commander appeared (the MPC started?): the run ends, zero current."""
        if not self.active or self.loop is None or self.loop.state not in ("armed", "running"):
            return
        others = self.other_commanders()
        if others:
            with self.lock:
                self.loop.stop("stopped", f"another node commands the valves: {', '.join(others)}")
            self.get_logger().error(f"{', '.join(others)} publish(es) {tp.VALVE_COMMAND}: experiment stopped")

    # -- the tick ------------------------------------------------------------------------------------
    def _step(self, now: int):
        """One loop tick (nothing published); None when inactive."""
        if self.loop is None or not self.active:
            return None
        t0 = time.perf_counter()
        out = self.loop.step(now)
        self._last_tick_mono = now
        if out.reason == "exception":
            self.get_logger().error(f"excitation exception, zero current: {self.loop.last_error}",
                                    throttle_duration_sec=1.0)
        if self.loop.latched is not None and self.end.ended(out.reason, now):
            text = f"experiment over ({out.reason}: {out.detail}); zero current from now on"
            if out.reason == "done":  # one call site per severity (rclpy refuses a change at one site)
                self.get_logger().info(text)
            else:
                self.get_logger().error(text)
        self.cmd_rate.add(time.monotonic())
        self._solve_ms = (time.perf_counter() - t0) * 1e3
        return out

    def _publish(self, out, stamp_ns: int, measured: bool) -> None:
        """Command first, then the held strokes (a measured tick of the run or its tail), then the status."""
        self.topics.command(stamp_ns, out.currents)
        if measured and out.index >= 0 and self.end.reference_due(self._last_tick_mono):
            self.topics.reference(stamp_ns, out.reference, np.zeros(len(JOINTS)))
        zeroed = 0.0 if out.running else 2.0
        values = [self._solve_ms, float("nan"), CONTROLLER_REASONS.index(controller_reason(out.reason)),
                  REASONS.index(out.reason), out.t_s, out.index, out.excitation, *divmod(int(stamp_ns), NS)]
        values += [v for u in out.model_inputs for v in (zeroed, u)]
        self.topics.status_values(values)

    def _watchdog(self) -> None:
        """No measurement for measurement_timeout_s: tick anyway (the loop zeroes); the run's end."""
        if not self.active or self.loop is None:
            return
        now = self.clocks.mono_ns()
        timeout = self.loop.settings.measurement_timeout_s
        if (now - self._last_meas_mono) / NS >= timeout and (now - self._last_tick_mono) / NS >= 0.9 * self.loop.ts:
            with self.lock:
                out = self._step(now)
            if out is not None:
                self._publish(out, self.clocks.ros_ns(), measured=False)
        if self.params["exit_when_done"] and self.end.exit_due(now):
            self.exit_code = self.end.exit_code
            self._publish_zero()
            self.get_logger().info(f"exit_when_done: exiting with {self.exit_code} ({self.end.reason})")
            self.context.try_shutdown()

    def _publish_zero(self) -> None:
        self.topics.zero(self.clocks.ros_ns())

    # -- parameters -----------------------------------------------------------------------------
    def _validate(self, changes: dict) -> tuple[bool, str]:
        """The experiment the changed parameters make must build (an amplitude beyond input_max, ...)."""
        try:
            experiment_from_params(self.params.config.model, {**self.params.values, **changes})
        except (ConfigError, ValueError) as e:
            return False, str(e)
        return True, ""

    # -- diagnostics ----------------------------------------------------------------------------
    def _diagnostics(self):
        now = time.monotonic()
        values = {"active": self.active, "joint": self.params["joint"], "signal": self.params["signal"],
                  "command_rate_hz": self.cmd_rate.rate(now), "measurement_rate_hz": self.meas_rate.rate(now)}
        loop = self.loop
        if loop is None:
            return 1, "unconfigured", values
        last = loop.last
        values.update({"state": loop.state, "reason": last.reason if last else "",
                       "detail": last.detail if last else "", "t_s": last.t_s if last else float("nan"),
                       "duration_s": loop.signal.duration_s,
                       "measurement_age_s": age_s(loop.stamp_ns, self.clocks.mono_ns()),
                       "inhibited": loop.inhibited or "", "last_error": loop.last_error})
        values.update({f"count.{k}": v for k, v in sorted(loop.counters.items())})
        level, message = health(self.active, loop.state, values["reason"], values["detail"])
        return level, message, values


def main(args=None) -> int:
    holder: dict = {}

    def build():
        holder["node"] = ExciteNode()
        return holder["node"]

    def freeze(nodes):  # what start-up allocated is never walked again: no long collection mid-run (as stack)
        gc.collect()
        gc.freeze()

    code = run(build, args, name="excite", after_start=freeze) or getattr(holder.get("node"), "exit_code", 0)
    if code:
        raise SystemExit(code)
    return 0
