"""``can_bridge``: CAN <-> ROS around :class:`~excavator_control.can.bridge.CanBridge` (lifecycle node).

Publishes /excavator/cylinder_states (JointState boom, arm, bucket: position = stroke m, effort =
load pressure Pa; a part missing in a PLC cycle is NaN; stamp = when the PLC cycle's last frame
arrived) for every PLC cycle and /excavator/chamber_pressures for every ``chamber_pressures_every``-th
(observers only), from the bridge's receive thread;
the one-process stack also hands each sample to the control cycle there (``sample_hooks``).

Commands: /excavator/valve_command (JointState, effort = currents [A]) is judged by its *stamp*: one
older than ``command_timeout_s`` is refused, so a stalled executor can never forward a backlog of
stale commands; the core owns the command timeout, the sensor-freshness gate and the clipping. In the
one-process stack :meth:`forward` hands the command over directly.

Lifecycle: configure opens the bus (a failed open is retried with backoff), streams the sensor topics
and sends frames with zero current and Enable 0; activate is the deliberate enable (it waits up to
``ENABLE_WAIT_S`` for fresh plausible data, then resets the PLC's latches and forwards commands);
deactivate sends zero current (Enable 0) at once; cleanup closes the bus. Every Ts the bridge's
receive thread runs the keep-alive (``on_period`` of the core): a frame whenever none went out since
the last one, so the PLC's watchdog sees a steady stream and the timeouts act within a sample, and
the ``timer_hooks`` (the one-process stack: the cycle on a missing sample). The executor only
supervises, every ``SUPERVISE_S``: while the receive thread is gone (bus down: reopen with backoff)
or stuck (no keep-alive for 10 Ts) it ticks the bridge itself. So nothing wakes the executor at 100 Hz
(its wait set over four nodes' services costs ~0.5 ms of interpreter time a wake).

Safety (:class:`~excavator_control.can.bridge.CanBridge`): every safety stop — the bridge's own, the
PLC's, and the controller's faults (its status ``reason`` in
:data:`~excavator_control.control.loop.LATCHING`, or a direct call in the one-process stack) —
latches zero current until ``ros2 service call /can_bridge/enable std_srvs/srv/Trigger`` (refused,
with the reason, while a cause is present) or a deactivate/activate cycle. /excavator/safety
(DiagnosticStatus, latched) says whether commands pass (level OK) or why not (WARN: not enabled,
ERROR: the latched fault); the controller holds zero and its path waits while it is not OK.

``sil_bus`` (:class:`SimBridgeNode`) is the same node with the simulated PLC and plant running in its
process on python-can's virtual bus (machines without vcan).
"""
from __future__ import annotations

import threading
import time

from diagnostic_msgs.msg import DiagnosticStatus
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.lifecycle.managed_entity import SimpleManagedEntity
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import Trigger

from excavator_control.control.loop import LATCHING, REASONS

from excavator_control.interfaces import messages as m
from excavator_control.interfaces import topics as tp
from excavator_control.params.schema import JOINTS, USES
from excavator_control.ros.diagnostics import Diagnostics
from excavator_control.ros.health import RateMeter, bridge_level
from excavator_control.ros.params import NodeParameters
from excavator_control.ros.qos import NoQosEventHandlers, publisher_qos, subscriber_qos
from excavator_control.ros.runtime import Clocks, guard_lifecycle, run_main, setup_or_destroy, to_msg
from excavator_control.ros.wire import LabelledArray, joint_state

NS = 1_000_000_000
ENABLE_WAIT_S = 5.0  # activation waits this long for fresh plausible data before giving up
SUPERVISE_S = 0.05  # the executor's check of the receive thread (the keep-alive itself runs there every Ts)


class _Forwarding(SimpleManagedEntity):
    """Commands reach the bus only while the node is active (lifecycle-managed)."""


class CanBridgeNode(NoQosEventHandlers, LifecycleNode):
    EXTRA_GROUPS: tuple[str, ...] = ()

    def __init__(self, name: str = "can_bridge", bus_factory=None, *, subscribe: bool = True, **kwargs):
        """``subscribe``: the valve command and the controller's status come by topic (multi-process
        layout); the one-process stack hands both over by calls, so a topic copy would send each
        command twice."""
        super().__init__(name, **kwargs)
        guard_lifecycle(self)
        self._subscribe = subscribe
        setup_or_destroy(self, lambda: self._setup(bus_factory))

    def _setup(self, bus_factory) -> None:
        self.clocks = Clocks(self)
        self.params = NodeParameters(self, "can_bridge", extra_groups=self.EXTRA_GROUPS)
        self._bus_factory = bus_factory
        self.bridge = None
        self.forwarding = _Forwarding()
        self.add_managed_entity(self.forwarding)
        self.sample_hooks: list = []  # called with each Sample in the receive thread (one-process stack)
        self.timer_hooks: list = []  # called every Ts by the keep-alive (one-process stack: missing samples)
        self.timer = None
        self.sub_cmd = None
        self._tx_lock = threading.Lock()
        self.pub_states = self.create_publisher(JointState, tp.CYLINDER_STATES, publisher_qos(tp.CYLINDER_STATES))
        self.pub_chambers = self.create_publisher(Float64MultiArray, tp.CHAMBER_PRESSURES,
                                                  publisher_qos(tp.CHAMBER_PRESSURES))
        self._chambers = LabelledArray(m.chamber_labels(JOINTS))
        self._chambers_every, self._samples = 1, 0
        self.sample_rate, self.cmd_rate = RateMeter(), RateMeter()
        self.counts = {"command_errors": 0, "stale_commands": 0, "publish_errors": 0, "hook_errors": 0}
        self.pub_safety = self.create_publisher(DiagnosticStatus, tp.SAFETY, publisher_qos(tp.SAFETY))
        self._safety_sent: tuple | None = None
        self.sub_status = None
        self.create_service(Trigger, "~/enable", self._srv_enable)
        self.diag = Diagnostics(self)
        self.diag.add("can_bridge", self._diagnostics)

    @property
    def interface(self) -> str:
        return self.params["interface"]

    @property
    def channel(self) -> str:
        return self.params["channel"]

    @property
    def active(self) -> bool:
        return self.forwarding.is_activated

    # -- lifecycle ------------------------------------------------------------------------------
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        from excavator_control.can.bridge import CanBridge  # noqa: PLC0415 - python-can, cantools

        from excavator_control.can.safety import PlausibilityLimits  # noqa: PLC0415

        cfg = self.params.config
        try:
            self.bridge = CanBridge(cfg.bridge, cfg.cylinders, cfg.protocol, bus_factory=self._bus_factory,
                                    on_sample=self._on_sample, logger=self.get_logger(), ts=cfg.sample_time_s,
                                    plausibility=PlausibilityLimits(supply_pressure_pa=cfg.model.supply_pressure_pa),
                                    on_period=self._keepalive)
        except Exception as e:
            self.get_logger().error(f"configure failed: {type(e).__name__}: {e}")
            self.bridge = None
            return TransitionCallbackReturn.FAILURE
        if self.bridge.start():
            self.get_logger().info(f"CAN {self.interface}/{self.channel} open")
        else:
            self.get_logger().warning(f"CAN {self.interface}/{self.channel} did not open ({self.bridge.last_error});"
                                      " retrying with backoff")
        if self._subscribe:
            self.sub_cmd = self.create_subscription(JointState, tp.VALVE_COMMAND, self._on_command,
                                                    subscriber_qos(tp.VALVE_COMMAND))
            self.sub_status = self.create_subscription(Float64MultiArray, tp.CONTROLLER_STATUS, self._on_status,
                                                       subscriber_qos(tp.CONTROLLER_STATUS))
        self._chambers_every = self.params["chamber_pressures_every"]
        self.timer = self.create_timer(SUPERVISE_S, self._supervise)
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        done, message = self.bridge.enable(wait_s=ENABLE_WAIT_S)  # activation is a deliberate enable
        self.get_logger().info(f"active: forwarding valve commands ({message})")
        return super().on_activate(state)

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        result = super().on_deactivate(state)
        self._send_zero()
        self.get_logger().info("inactive: zero current sent, commands no longer forwarded")
        return result

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._teardown()
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.forwarding.on_deactivate(state)
        self._send_zero()
        self._teardown()
        return TransitionCallbackReturn.SUCCESS

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.forwarding.on_deactivate(state)
        self._send_zero()
        return TransitionCallbackReturn.SUCCESS

    def close(self) -> None:
        """Process exit: zero current out, bus closed."""
        self.forwarding.on_deactivate(None)
        self._send_zero()
        if self.bridge is not None:
            self.bridge.close()

    def _teardown(self) -> None:
        if self.timer is not None:
            self.destroy_timer(self.timer)
            self.timer = None
        for sub in (self.sub_cmd, self.sub_status):
            if sub is not None:
                self.destroy_subscription(sub)
        self.sub_cmd = self.sub_status = None
        if self.bridge is not None:
            self.bridge.close()  # joins the receive thread
            self.bridge = None

    def _send_zero(self) -> None:
        if self.bridge is not None:
            self.bridge.disable()  # a deliberate stop: zero current, Enable 0 (not a fault)
            self._tick()

    # -- safety ---------------------------------------------------------------------------------------
    def _srv_enable(self, request, response):
        """The deliberate re-enable after a safety stop (refused, with the reason, while a cause holds)."""
        if self.bridge is None or not self.active:
            response.success, response.message = False, "not active: configure and activate the can_bridge first"
        else:
            response.success, response.message = self.bridge.enable()
            self._tick()
        self.get_logger().info(f"enable requested: {response.message}")
        return response

    def _on_status(self, msg: Float64MultiArray) -> None:
        """The controller's fault (multi-process layout): latch the stop, as the one-process stack does."""
        try:
            code = int(m.controller_status_values(msg, JOINTS).get("reason", 0))
        except (KeyError, ValueError):
            return
        if self.bridge is not None and 0 <= code < len(REASONS) and REASONS[code] in LATCHING:
            self.bridge.trip(f"controller:{REASONS[code]}", "the controller's fail-safe zeroed the valves")
            self._tick()

    def publish_safety(self) -> None:
        """/excavator/safety on every change: OK (commands pass), WARN (not enabled), ERROR (latched)."""
        bridge = self.bridge
        if bridge is None:
            state = (1, "unconfigured", "")
        else:
            fault = bridge.latch.fault
            if fault is not None:
                state = (2, f"safety stop: {fault.reason}", fault.detail)
            elif not (bridge.enabled and self.active):
                state = (1, "not enabled", "")
            else:
                state = (0, "commands pass", "")
        if state == self._safety_sent:
            return
        self._safety_sent = state
        level, message, detail = state
        values = {"detail": detail, "enable": "ros2 service call /can_bridge/enable std_srvs/srv/Trigger"}
        try:
            self.pub_safety.publish(to_msg(DiagnosticStatus, m.diagnostic_status_fields(
                "can_bridge/safety", level, message, values=values)))
        except Exception:
            if self.context.ok():
                raise
            self.counts["publish_errors"] += 1  # the context went down meanwhile (Ctrl-C)

    # -- command path ---------------------------------------------------------------------------------
    def forward(self, currents, stamp_mono_ns: int) -> bool:
        """Send ``currents`` [A] computed from the sample measured at ``stamp_mono_ns`` (monotonic) now.
        True if they reached the bus with Enable 1 (active, enabled, fresh, sensors fresh)."""
        bridge = self.bridge
        if bridge is None or not self.active:
            return False
        try:
            bridge.command(currents, now=stamp_mono_ns / NS)
        except ValueError as e:  # the bridge sends zero now
            self.counts["command_errors"] += 1
            self.get_logger().warning(f"valve command refused: {e}", throttle_duration_sec=2.0)
        self.cmd_rate.add(time.monotonic())
        self._tick()
        return bridge.output in ("active", "holding_zero")

    def _on_command(self, msg: JointState) -> None:
        if self.bridge is None or not self.active:
            return
        try:
            currents = m.efforts(msg, JOINTS)
        except ValueError as e:
            self.counts["command_errors"] += 1
            self.get_logger().warning(f"valve command refused: {e}", throttle_duration_sec=2.0)
            return
        age = (self.clocks.ros_ns() - m.header_stamp_ns(msg)) / NS
        if not -self.bridge.command_timeout <= age <= self.bridge.command_timeout:
            self.counts["stale_commands"] += 1  # a backlog or a clock jump: never forwarded
            return
        self.forward(currents, self.clocks.mono_ns() - int(age * NS))

    def _tick(self) -> None:
        with self._tx_lock:  # the receive thread, the executor's services and the supervisor
            if self.bridge is not None:
                self.bridge.tick()

    def _supervise(self) -> None:
        """The executor's check (``SUPERVISE_S``): the keep-alive when the receive thread is gone; a bare
        tick (the bridge's gate: zero after the command timeout) when it is stuck, because its hooks wait
        for the locks the stuck thread holds."""
        bridge = self.bridge
        if bridge is not None and bridge.period_overdue():
            if not bridge.rx_alive():
                self._keepalive()
                return
            self._tick()
        self.publish_safety()

    def _keepalive(self) -> None:
        """Every Ts from the receive thread (:meth:`_supervise` while it is gone)."""
        if not self.context.ok():  # shutting down: frames only (zero: the bridge was disabled), no topics
            self._tick_if_quiet()
            return
        for hook in self.timer_hooks:
            try:
                hook()
            except Exception as e:  # the bridge's own timeouts still hold
                self.counts["hook_errors"] += 1
                self.get_logger().error(f"timer hook failed: {type(e).__name__}: {e}", throttle_duration_sec=1.0)
        self._tick_if_quiet()
        self.publish_safety()

    def _tick_if_quiet(self) -> None:
        """A frame when none went out this period (the PLC's watchdog sees a steady stream)."""
        bridge = self.bridge
        if bridge is not None and bridge.clock() - bridge.last_sent_at >= 0.9 * self.params.config.sample_time_s:
            self._tick()

    # -- measurement path (bridge receive thread) -----------------------------------------------
    def _on_sample(self, sample) -> None:
        """Each PLC cycle: first the control cycle (one-process stack), then the topics for observers."""
        if not self.context.ok():  # shutting down (Ctrl-C): the bridge's own timeouts hold the valves at zero
            return
        stamp = self.clocks.to_ros(int(sample.stamp * NS))
        for hook in self.sample_hooks:
            try:
                hook(sample, stamp)
            except Exception as e:  # the cycle's own fail-safes hold; the bridge's timeouts zero the valves
                if not self.context.ok():
                    return  # shut down while the cycle published: nothing to report
                self.counts["hook_errors"] += 1
                self.get_logger().error(f"control cycle failed: {type(e).__name__}: {e}", throttle_duration_sec=1.0)
        strokes, p_load, chambers = sample.arrays()
        self._samples += 1
        try:
            self.pub_states.publish(joint_state(stamp, JOINTS, strokes, (), p_load))
            if self._samples % self._chambers_every == 0:
                self.pub_chambers.publish(self._chambers.msg(chambers))
        except Exception:  # publisher destroyed during shutdown
            self.counts["publish_errors"] += 1
            return
        self.sample_rate.add(time.monotonic())

    # -- diagnostics ----------------------------------------------------------------------------
    def _diagnostics(self):
        now = time.monotonic()
        values = {"interface": self.interface, "channel": self.channel, "active": self.active,
                  "cylinder_states_rate_hz": self.sample_rate.rate(now), "command_rx_rate_hz": self.cmd_rate.rate(now),
                  **self.counts}
        if self.bridge is None:
            return 0, "unconfigured (bus closed)", {**values, "ready": False}
        d = self.bridge.diagnostics()
        values["stop_reason"] = self.bridge.stop_reason() or ""
        values.update(d)
        health = {k[len("health."):]: v for k, v in d.items() if k.startswith("health.")}
        level, message = bridge_level(health, self.bridge.output, self.active)
        values["ready"] = bool(health.get("ok")) and self.active and self.bridge.enabled
        return level, message, values


class SimBridgeNode(CanBridgeNode):
    """``sil_bus``: the bridge, and the simulated PLC + plant of ``simulation.*`` in the same process on
    python-can's in-process virtual bus (the bridge's ``channel``): real frames, counters, CRCs, watchdogs."""

    EXTRA_GROUPS = USES["plc_sim"]

    def _setup(self, bus_factory) -> None:
        super()._setup(bus_factory)
        from excavator_control.ros.nodes.plc_sim import SimulatedPlc  # noqa: PLC0415
        from excavator_control.ros.runtime import StartupError  # noqa: PLC0415

        if self.interface != "virtual":
            raise StartupError(f"sil_bus runs the simulated PLC on python-can's in-process bus: parameter"
                               f" 'interface' = {self.interface!r} is invalid: allowed 'virtual'")
        self.plc = SimulatedPlc(self, self.params.config, "virtual", self.channel)

    def close(self) -> None:
        super().close()
        self.plc.close()


def main(args=None) -> int:
    return run_main(CanBridgeNode, args, name="can_bridge")


def sil_main(args=None) -> int:
    return run_main(SimBridgeNode, args, name="can_bridge")
