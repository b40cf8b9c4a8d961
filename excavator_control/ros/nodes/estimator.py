"""``estimator``: the three joints' EKFs on every PLC sample (node around EstimatorLoop).

Subscribes /excavator/cylinder_states (stroke m, load pressure Pa) and /excavator/valve_command
(stamped: the EKF's model input of a cycle is the command computed from the sample 1 + d cycles
earlier, found by its stamp, dead zone inverted — :class:`~excavator_control.estimation.loop.EstimatorLoop`).
In the one-process stack the bridge's sample is handed over by a direct call (:meth:`update`) and the
applied command by :meth:`record_command`, with no topic in between.

Publishes /excavator/state_estimate (JointState: position = stroke m, velocity m/s, effort = load
pressure Pa) and, when ``ekf.disturbance_enabled``, /excavator/disturbance_estimate (JointState,
effort = Pa), both stamped with the measurement's stamp. Lost samples are predicted; a joint with a
missing part is predicted only; stale measurements publish nothing (the controller's timeout zeroes
the valves) and the filter re-initializes from the next one. ``ekf.*`` changes rebuild the filters.
"""
from __future__ import annotations

import threading
import time

from rclpy.node import Node
from sensor_msgs.msg import JointState

from excavator_control.control.reference import age_s
from excavator_control.estimation.loop import EstimatorLoop
from excavator_control.interfaces import messages as m
from excavator_control.interfaces import topics as tp
from excavator_control.params.schema import JOINTS
from excavator_control.ros.diagnostics import Diagnostics
from excavator_control.ros.health import RateMeter
from excavator_control.ros.params import NodeParameters
from excavator_control.ros.qos import NoQosEventHandlers, publisher_qos, subscriber_qos
from excavator_control.ros.runtime import Clocks, run_main, setup_or_destroy
from excavator_control.ros.wire import joint_state


WATCH_S = 0.1  # the stale-measurement warning's check (a log line and a counter: not on any stop path)


class EstimatorNode(NoQosEventHandlers, Node):
    def __init__(self, name: str = "estimator", *, subscribe: bool = True, **kwargs):
        """``subscribe`` False: the one-process stack hands samples over by :meth:`update`."""
        super().__init__(name, **kwargs)
        setup_or_destroy(self, lambda: self._setup(subscribe))

    def _setup(self, subscribe: bool) -> None:
        self.clocks = Clocks(self)
        self.params = NodeParameters(self, "estimator", on_change=self._changed)
        self.lock = threading.RLock()
        self.loop = self._build()
        self.pub_est = self.create_publisher(JointState, tp.STATE_ESTIMATE, publisher_qos(tp.STATE_ESTIMATE))
        self.pub_dist = self.create_publisher(JointState, tp.DISTURBANCE_ESTIMATE,
                                              publisher_qos(tp.DISTURBANCE_ESTIMATE))
        if subscribe:
            self.create_subscription(JointState, tp.CYLINDER_STATES, self._on_measurement,
                                     subscriber_qos(tp.CYLINDER_STATES))
            self.create_subscription(JointState, tp.VALVE_COMMAND, self._on_command, subscriber_qos(tp.VALVE_COMMAND))
        self.meas_rate, self.est_rate = RateMeter(), RateMeter()
        self.stale_events = 0
        self._was_stale = False
        self._last_mono: int | None = None
        self.create_timer(WATCH_S, self._watch)
        self.diag = Diagnostics(self)
        self.diag.add("estimator", self._diagnostics)
        self.get_logger().info(f"estimator up: {len(JOINTS)} EKFs, disturbance state"
                               f" {'on' if self.loop.est.disturbance else 'off'}")

    def _build(self) -> EstimatorLoop:
        cfg = self.params.config
        return EstimatorLoop(cfg.model, cfg.ekf, self.params["measurement_timeout_s"])

    def _changed(self, changes: dict) -> None:
        with self.lock:
            if any(k.startswith("ekf.") for k in changes):
                commands = self.loop._commands
                self.loop = self._build()
                self.loop._commands = commands
                self.get_logger().info("filters rebuilt with the new tuning (re-initialize on the next sample)")
            if "measurement_timeout_s" in changes:
                self.loop.timeout_s = float(changes["measurement_timeout_s"])

    # -- the one-process stack's entry (and the topic path's) ------------------------------------------
    def update(self, stamp_ns: int, strokes, load_pressures):
        """EKF update with the sample measured at ``stamp_ns`` (the loop's clock): the estimate (3, 3|4)
        or None (nothing published: see :meth:`publish`)."""
        with self.lock:
            est = self.loop.update(stamp_ns, strokes, load_pressures)
        self._last_mono = self.clocks.mono_ns()
        self.meas_rate.add(time.monotonic())
        return est

    def publish(self, est, stamp_ns: int) -> None:
        """/excavator/state_estimate (and the disturbance) stamped ``stamp_ns`` (ROS time of the measurement)."""
        if est is None:
            return
        if est.shape[1] > 3:
            self.pub_dist.publish(joint_state(stamp_ns, JOINTS, effort=est[:, 3]))
        self.pub_est.publish(joint_state(stamp_ns, JOINTS, est[:, 0], est[:, 1], est[:, 2]))
        self.est_rate.add(time.monotonic())

    def record_command(self, stamp_ns: int, model_inputs) -> None:
        with self.lock:
            self.loop.record_command(stamp_ns, model_inputs)

    def record_applied(self, stamp_ns: int, currents) -> None:
        with self.lock:
            self.loop.record_applied(stamp_ns, currents)

    # -- topics ---------------------------------------------------------------------------------
    def _on_command(self, msg: JointState) -> None:
        try:
            currents = m.efforts(msg, JOINTS)
        except ValueError as e:
            self.get_logger().warning(f"valve command ignored: {e}", throttle_duration_sec=5.0)
            return
        with self.lock:
            self.loop.set_command(currents, m.header_stamp_ns(msg))

    def _on_measurement(self, msg: JointState) -> None:
        try:
            y, _, p = m.joint_state_arrays(msg, JOINTS)
        except ValueError as e:
            self.get_logger().warning(f"cylinder state ignored: {e}", throttle_duration_sec=5.0)
            return
        stamp = m.header_stamp_ns(msg)
        self.publish(self.update(stamp, y, p), stamp)

    def _watch(self) -> None:
        last = self._last_mono
        stale = last is not None and (self.clocks.mono_ns() - last) / 1e9 > self.loop.timeout_s
        if stale and not self._was_stale:
            self.stale_events += 1
            self.get_logger().warning("cylinder states stale: no estimate published until they return")
        self._was_stale = stale

    def _diagnostics(self):
        now = time.monotonic()
        loop = self.loop
        age = age_s(self._last_mono, self.clocks.mono_ns())
        values = {"measurement_rate_hz": self.meas_rate.rate(now), "estimate_rate_hz": self.est_rate.rate(now),
                  "measurement_age_s": age, "measurement_timeout_s": loop.timeout_s,
                  "stale_events": self.stale_events, "rejected_innovations": loop.rejected(),
                  **{f"rejected.{f.name}": f.rejected for f in loop.est.filters},
                  **{f"reinitialized.{f.name}": f.reinitialized for f in loop.est.filters},
                  **{f"counters.{k}": v for k, v in sorted(loop.counters.items())}}
        values["ready"] = loop.estimate is not None and age <= loop.timeout_s
        if self._last_mono is None:
            return 3, "no cylinder states received yet", values
        if age > loop.timeout_s:
            return 3, f"measurements stale ({age:.3f} s old): no estimate, re-initializing on the next", values
        if loop.estimate is None:
            return 1, "initializing", values
        return 0, "estimating", values


def main(args=None) -> int:
    return run_main(EstimatorNode, args, name="estimator")
