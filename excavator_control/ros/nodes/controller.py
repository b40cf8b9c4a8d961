"""``controller``: ANMPC or LMPC on every state estimate (lifecycle node around ControllerLoop).

Event-driven: each /excavator/state_estimate (or, in the one-process stack, each PLC sample handed
over by a direct call) runs one tick of :class:`~excavator_control.control.loop.ControllerLoop` and
publishes /excavator/valve_command (JointState, effort = valve currents [A], stamped with the
measurement it was computed from), /excavator/reference (the reference tracked this tick) and
/excavator/controller_status. A watchdog timer (every Ts) only zeroes: while no estimate came for
``estimate_timeout_s`` it ticks the loop every Ts, whose fail-safe sends zero current (in the
one-process stack the bridge's keep-alive, in its receive thread, calls :meth:`watchdog`: no timer).

Clocks: the loop runs on the monotonic clock (timeouts, path time); message stamps are ROS time and
converted keeping their age, so a ROS clock jump cannot move the machine; a jump of more than
``CLOCK_JUMP_S`` between two estimates is a fault (zero, reason ``clock_jump``, which latches the bridge).

Safety: /excavator/safety (from the bridge) not OK -> the loop holds zero, u(k-1) = 0, and its path
waits (reason ``safety_stop``); in the one-process stack the bridge's state is handed over directly.

Lifecycle: configure builds both solvers (anmpc and lmpc) and subscribes; activate enables the
lifecycle publishers (commanding starts from u(k-1) = 0); deactivate publishes zero current, then
stops. ``ros2 param set /controller controller_type lmpc`` switches bumplessly; ``mpc.*`` rebuilds the
solvers live (u(k-1) carried over); the machine's keys are read-only.
"""
from __future__ import annotations

import collections
import threading
import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from trajectory_msgs.msg import JointTrajectory

from excavator_control.control.loop import REASONS, ControllerLoop, ControlOutput
from excavator_control.control.reference import NS, age_s, make_trajectory
from excavator_control.interfaces import messages as m
from excavator_control.interfaces import topics as tp
from excavator_control.params.schema import JOINTS
from excavator_control.ros.commander import CommanderTopics
from excavator_control.ros.diagnostics import Diagnostics
from excavator_control.ros.health import RateMeter
from excavator_control.ros.params import NodeParameters
from excavator_control.ros.qos import NoQosEventHandlers, subscriber_qos
from excavator_control.ros.runtime import Clocks, guard_lifecycle, run_main, setup_or_destroy, warm_up

STATUS_EXTRA = ("latency_ms", "path_s", "rate", "index", "stamp_sec", "stamp_nsec")
TAKEN_KEPT = 16  # references taken by a call whose topic copy may still be queued
CLOCK_JUMP_S = 0.02  # a ROS clock step beyond this between two estimates is a fault


class ControllerNode(NoQosEventHandlers, LifecycleNode):
    def __init__(self, name: str = "controller", *, subscribe: bool = True, **kwargs):
        """``subscribe`` False: the one-process stack hands samples over by :meth:`tick` (no estimate topic)."""
        super().__init__(name, **kwargs)
        guard_lifecycle(self)
        self._subscribe = subscribe
        setup_or_destroy(self, self._setup)

    def _setup(self) -> None:
        self.clocks = Clocks(self)
        self.params = NodeParameters(self, "controller", validator=self._validate, on_change=self._changed)
        self.lock = threading.RLock()  # the executor and (one-process stack) the bridge's receive thread
        self.loop: ControllerLoop | None = None
        self._candidate = None
        # stamps of references handed over by a call: their topic copies are ignored, also one that
        # arrives after a newer reference was taken (the executor may run the copy late)
        self._taken: collections.deque[int] = collections.deque(maxlen=TAKEN_KEPT)
        self._subs: list = []
        self.timer = None
        self._last_tick_mono = 0
        self._last_estimate_mono = 0
        self.topics = CommanderTopics(self, STATUS_EXTRA)
        self.cmd_rate, self.est_rate = RateMeter(), RateMeter()
        self._solve_ms: list[float] = []
        self.latency_ms: list[float] = []
        self.diag = Diagnostics(self)
        self.diag.add("controller", self._diagnostics)

    @property
    def active(self) -> bool:
        return self.topics.active

    # -- lifecycle ------------------------------------------------------------------------------
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        cfg = self.params.config
        try:
            t0 = time.perf_counter()
            loop = ControllerLoop(cfg.model, cfg.mpc, self.params["controller_type"], self.params["estimate_timeout_s"],
                                  governor=cfg.governor)
        except Exception as e:
            self.get_logger().error(f"configure failed: {type(e).__name__}: {e}")
            return TransitionCallbackReturn.FAILURE
        with self.lock:
            self.loop = loop
        if self._subscribe:
            self._subs = [
                self.create_subscription(JointState, tp.STATE_ESTIMATE, self._on_estimate,
                                         subscriber_qos(tp.STATE_ESTIMATE)),
                self.create_subscription(JointState, tp.DISTURBANCE_ESTIMATE, self._on_disturbance,
                                         subscriber_qos(tp.DISTURBANCE_ESTIMATE)),
                self.create_subscription(DiagnosticStatus, tp.SAFETY, self._on_safety, subscriber_qos(tp.SAFETY)),
            ]
        self._subs.append(self.create_subscription(JointTrajectory, tp.REFERENCE_TRAJECTORY, self._on_trajectory,
                                                   subscriber_qos(tp.REFERENCE_TRAJECTORY)))
        if self._subscribe:  # the one-process stack calls watchdog() from the bridge's keep-alive
            self.timer = self.create_timer(cfg.sample_time_s, self.watchdog)
        warm_up(JointTrajectory, JointState, Float64MultiArray, DiagnosticStatus)  # first use: ~45 ms of GIL
        self.get_logger().info(f"configured: solvers {list(loop.mc.controllers)} built in"
                               f" {(time.perf_counter() - t0) * 1e3:.0f} ms, Np = {cfg.mpc.prediction_horizon},"
                               f" Nm = {cfg.mpc.control_horizon}")
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        with self.lock:
            self.loop.mc.zero()  # start from u(k-1) = 0: the bridge was sending zero
        self.get_logger().info(f"active: commanding the valves ({self.loop.kind})")
        return super().on_activate(state)

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._publish_zero("deactivated")
        self.get_logger().info("inactive: zero current published, commanding stopped")
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._teardown()
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        if self.active:
            self._publish_zero("shutdown")
        self._teardown()
        return TransitionCallbackReturn.SUCCESS

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._publish_zero("error")
        return TransitionCallbackReturn.SUCCESS

    def close(self) -> None:
        """Process exit (Ctrl-C): a last zero command if we were commanding."""
        if self.active:
            try:
                self._publish_zero("exit")
            except Exception:  # the context may be gone already
                pass

    def _teardown(self) -> None:
        if self.timer is not None:
            self.destroy_timer(self.timer)
            self.timer = None
        for s in self._subs:
            self.destroy_subscription(s)
        self._subs = []
        self._taken.clear()  # the next configure takes the latched reference again
        with self.lock:
            self.loop = None

    # -- inputs ---------------------------------------------------------------------------------
    def _on_estimate(self, msg: JointState) -> None:
        try:
            est = m.estimate_from_joint_state(msg, JOINTS)
        except ValueError as e:
            self.get_logger().warning(f"state estimate ignored: {e}", throttle_duration_sec=5.0)
            return
        stamp = m.header_stamp_ns(msg)
        self.est_rate.add(time.monotonic())
        self._last_estimate_mono = self.clocks.mono_ns()
        jump = self.clocks.jump_ns()
        with self.lock:
            if self.loop is None:
                return
            if abs(jump) > CLOCK_JUMP_S * NS and self.active:
                self.loop.last_error = f"the ROS clock stepped {jump / 1e6:+.1f} ms"
                self.get_logger().error(f"{self.loop.last_error}: zero current (a fault: re-enable the bridge)")
                out = self.loop.zero("clock_jump", self.loop.last.index if self.loop.last else -1)
            else:
                self.loop.set_estimate(est, self.clocks.to_mono(stamp))
                out = self.step(self.clocks.mono_ns())
        if out is not None:
            self.publish_tick(out, stamp, (self.clocks.ros_ns() - stamp) / 1e6)

    def _on_safety(self, msg: DiagnosticStatus) -> None:
        level = msg.level[0] if isinstance(msg.level, (bytes, bytearray)) else int(msg.level)
        self.inhibit(None if level == 0 else msg.message or "not enabled")

    def inhibit(self, reason: str | None) -> None:
        """The bridge's state: why no command passes (the loop holds zero, the path waits), or None."""
        with self.lock:
            if self.loop is not None:
                if reason != self.loop.inhibited and reason is not None:
                    self.get_logger().warning(f"bridge not passing commands ({reason}): holding zero")
                self.loop.inhibit(reason)

    def _on_disturbance(self, msg: JointState) -> None:
        try:
            d = m.efforts(msg, JOINTS)
        except ValueError as e:
            self.get_logger().warning(f"disturbance estimate ignored: {e}", throttle_duration_sec=5.0)
            return
        with self.lock:
            if self.loop is not None:
                self.loop.set_disturbance(d, self.clocks.to_mono(m.header_stamp_ns(msg)))

    def _on_trajectory(self, msg: JointTrajectory) -> None:
        stamp = m.header_stamp_ns(msg)
        if stamp in self._taken:  # the one-process stack handed this one over already
            return
        try:
            _, t, strokes, vel = m.trajectory_arrays(msg, JOINTS)
            traj = make_trajectory(self.clocks.to_mono(stamp), t, strokes, vel, self.params.config.sample_time_s)
        except (ValueError, KeyError) as e:
            self.get_logger().error(f"reference trajectory refused (keeping the previous one): {e}")
            return
        self._set_trajectory(traj)

    def take_reference(self, reference, stamp_ns: int) -> None:
        """The planner's reference (None: stop) starting at ``stamp_ns`` (ROS time), by a call: the
        one-process stack's planner hands it over before publishing it, and its topic copy (same stamp)
        is then ignored. A runtime path change so reaches the loop without the message's ~50 ms of
        serialization, which the machine would travel past the new path's start."""
        if self.loop is None:
            return
        traj = (make_trajectory(self.clocks.to_mono(stamp_ns), reference.t, reference.strokes,
                                reference.stroke_velocities, self.params.config.sample_time_s)
                if reference is not None else None)
        self._taken.append(int(stamp_ns))
        self._set_trajectory(traj)

    def _set_trajectory(self, traj) -> None:
        with self.lock:
            if self.loop is None:
                return
            self.loop.set_trajectory(traj)
        if traj is None:
            self.get_logger().info("empty reference trajectory: stop, zero current")
        else:
            start = (traj.start_ns - self.clocks.mono_ns()) / NS
            self.get_logger().info(f"reference trajectory: {len(traj)} samples, {traj.duration_s:.2f} s,"
                                   f" starts in {start:.2f} s")

    # -- the tick (also the one-process stack's entry) ------------------------------------------------
    def set_estimate(self, estimate, mono_ns: int) -> None:
        self._last_estimate_mono = self.clocks.mono_ns()
        with self.lock:
            if self.loop is not None:
                self.loop.set_estimate(estimate, mono_ns)

    def step(self, mono_ns: int) -> ControlOutput | None:
        """One loop tick at ``mono_ns`` (nothing published: see :meth:`publish_tick`). None when not
        active (nothing is commanded)."""
        with self.lock:
            if self.loop is None or not self.active:
                return None
            out = self.loop.step(mono_ns)
            self._last_tick_mono = mono_ns
            if out.reason == "exception":
                self.get_logger().error(f"controller exception, zero current: {self.loop.last_error}",
                                        throttle_duration_sec=1.0)
        self.cmd_rate.add(time.monotonic())
        self._solve_ms.append(out.solve_ms)
        return out

    def applied_zero(self) -> None:
        with self.lock:
            if self.loop is not None:
                self.loop.applied_zero()

    def publish_tick(self, out: ControlOutput, stamp_ns: int, latency_ms: float) -> None:
        """What a tick commanded, for observers and bags: the valve command and the tracked reference
        (stamped ``stamp_ns``, ROS time of the measurement) and the status with the sample -> command
        latency [ms]. On the one-process path this runs after the frame went out."""
        self.topics.command(stamp_ns, out.currents)
        if out.index >= 0:
            self.topics.reference(stamp_ns, out.reference, out.reference_velocity)
        self.latency_ms.append(latency_ms)
        values = [out.solve_ms, m.CONTROLLER_KINDS.index(out.kind), REASONS.index(out.reason), latency_ms,
                  out.path_s, out.rate, out.index, *divmod(int(stamp_ns), NS)]
        values += [v for pair in zip(out.status, out.model_inputs) for v in pair]
        self.topics.status_values(values)

    def watchdog(self) -> None:
        """No estimate for estimate_timeout_s: tick every Ts anyway, so the loop's fail-safe zeroes the
        valves (and says why in its status) and the bridge still sees a live controller."""
        if not self.active or self.loop is None:
            return
        ts = self.params.config.sample_time_s
        with self.lock:  # the time read under the lock: a tick of the receive thread cannot slip in between
            if self.loop is None:
                return
            now = self.clocks.mono_ns()
            quiet = (now - self._last_estimate_mono) / NS >= self.loop.estimate_timeout_s
            out = self.step(now) if quiet and (now - self._last_tick_mono) / NS >= 0.9 * ts else None
        if out is not None:
            self.publish_tick(out, self.clocks.ros_ns(), float("nan"))

    def _publish_zero(self, reason: str) -> None:
        with self.lock:
            if self.loop is not None:
                self.loop.zero(reason)
        self.topics.zero(self.clocks.ros_ns())

    # -- parameters -----------------------------------------------------------------------------
    def _validate(self, changes: dict) -> tuple[bool, str]:
        """Tuning changes: build the new solvers now (a failure refuses the change)."""
        self._candidate = None
        if self.loop is None or not any(k.startswith("mpc.") for k in changes):
            return True, ""
        from excavator_control.control.mpc import MachineController  # noqa: PLC0415 - osqp
        from excavator_control.params.config import config_from_params  # noqa: PLC0415
        from excavator_control.ros.declarations import sections_of  # noqa: PLC0415

        cfg = config_from_params(sections_of("controller", {**self.params.values, **changes}))
        self._candidate = MachineController(cfg.model, cfg.mpc, kind=self.loop.kind, kinds=("anmpc", "lmpc"))
        return True, ""

    def _changed(self, changes: dict) -> None:
        with self.lock:
            if self.loop is None:
                self._candidate = None
                return
            if self._candidate is not None:
                self.loop.replace_machine(self._candidate)
                self._candidate = None
                self.get_logger().info("solvers rebuilt with the new tuning (u(k-1) carried over)")
            if "controller_type" in changes:
                self.loop.set_kind(changes["controller_type"])
                self.get_logger().info(f"switched to {changes['controller_type']} (bumpless)")
            if "estimate_timeout_s" in changes:
                self.loop.estimate_timeout_s = float(changes["estimate_timeout_s"])
            if any(k.startswith("governor.") for k in changes):
                self.loop.set_governor(self._governor(changes))
                self.get_logger().info("governor settings changed (path time and rate carried over)")

    def _governor(self, changes: dict):
        from excavator_control.params.config import config_from_params  # noqa: PLC0415
        from excavator_control.ros.declarations import sections_of  # noqa: PLC0415

        return config_from_params(sections_of("controller", {**self.params.values, **changes})).governor

    # -- diagnostics ----------------------------------------------------------------------------
    def _diagnostics(self):
        now = time.monotonic()
        solve, self._solve_ms = self._solve_ms[-200:], self._solve_ms[-200:]
        lat, self.latency_ms = self.latency_ms[-200:], self.latency_ms[-200:]
        lat = [v for v in lat if np.isfinite(v)]
        values = {"controller_type": self.params["controller_type"], "active": self.active,
                  "command_rate_hz": self.cmd_rate.rate(now), "estimate_rate_hz": self.est_rate.rate(now)}
        loop = self.loop
        if loop is None:
            return 0, "unconfigured", {**values, "ready": False}
        last = loop.last
        values.update({
            "kind_running": loop.kind, "estimate_age_s": age_s(loop.estimate_ns, self.clocks.mono_ns()),
            "trajectory_samples": len(loop.trajectory) if loop.trajectory is not None else 0,
            "reference_index": last.index if last else -1, "path_s": loop.path_s,
            "reason": last.reason if last else "",
            "solve_ms_mean": float(np.mean(solve)) if solve else 0.0,
            "solve_ms_max": float(np.max(solve)) if solve else 0.0,
            "latency_ms_p50": float(np.percentile(lat, 50)) if lat else float("nan"),
            "latency_ms_max": float(np.max(lat)) if lat else float("nan"), "last_error": loop.last_error,
            "ready": self.active and last is not None and last.reason in ("ok", "no_trajectory"),
        })
        values.update({f"failsafe.{k}": v for k, v in sorted(loop.counters.items())})
        values.update({f"solver_failures.{k}": v for k, v in loop.solver_failures().items() if v})
        if not self.active:
            return 0, f"inactive ({loop.kind}): not commanding", values
        if last is None or last.reason == "ok":
            held = last is not None and bool(np.any(last.status != 0))
            text = f"tracking with {loop.kind}" + (", solver held/zeroed a joint" if held else "")
            return (1 if held else 0), text, values
        level = 1 if last.reason == "no_trajectory" else 2
        return level, f"zero current: {last.reason}", values


def main(args=None) -> int:
    return run_main(ControllerNode, args, name="controller")
