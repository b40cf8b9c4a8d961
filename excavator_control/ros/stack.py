"""The machine's nodes in one process and one executor, the critical path by direct calls.

``stack`` (the machine) and ``sim_stack`` (with the simulated PLC and plant in the bridge's process,
python-can's virtual bus) run ``can_bridge``, ``estimator``, ``controller`` and ``planner`` — the same
nodes with their topics, parameters, services and lifecycle — in one process. Each coherent PLC sample
goes sample -> EKF -> MPC -> command frame synchronously in the bridge's receive thread, in the cycle
it arrived (:class:`~excavator_control.can.link.ControlLink`, the object ``excavator-faults`` runs; an
overdue sample: the same on the EKF's prediction, from the bridge's keep-alive in the same thread,
two in a row at most); the topics are still published for observers and bags, but nothing on the
critical path waits for DDS or for the executor, and nothing wakes the executor at 100 Hz. The
controller's watchdog (zero when samples stop) runs in that keep-alive too. The planner reads the
newest estimate by a call and hands every reference to the controller by a call before it publishes
it (a runtime path change reaches the loop without ~50 ms of message (de)serialization).

Real-time hygiene (``can_bridge`` parameters): ``realtime_priority`` > 0 puts the receive thread (the
critical path) under SCHED_FIFO; ``cpu_affinity`` pins the process; both warn instead of failing when
not permitted. The garbage collector is frozen after start-up and run between cycles, not inside one.

Options: ``--no-activate`` leaves the lifecycle nodes unconfigured (``ros2 lifecycle set``);
``--no-autostart-lifecycle`` is the same.
"""
from __future__ import annotations

import argparse
import gc
import os
import sys
import time

from rclpy.utilities import remove_ros_args

from excavator_control.can.link import ControlLink
from excavator_control.control.cycle import ControlCycle
from excavator_control.ros.nodes.can_bridge import CanBridgeNode, SimBridgeNode
from excavator_control.ros.nodes.controller import ControllerNode
from excavator_control.ros.nodes.estimator import EstimatorNode
from excavator_control.ros.nodes.planner import PlannerNode
from excavator_control.ros.runtime import run_main

NS = 1_000_000_000
GC_EVERY = 50  # cycles between young-generation collections (run right after a command went out)


class _Estimator:
    """The estimator node as the cycle sees it (monotonic stamps; messages stamped in ROS time)."""

    def __init__(self, node: EstimatorNode):
        self.node, self.ros_stamp = node, 0

    def update(self, stamp_ns, strokes, load_pressures):
        return self.node.update(stamp_ns, strokes, load_pressures)

    def record_command(self, stamp_ns, model_inputs):
        self.node.record_command(stamp_ns, model_inputs)

    def record_applied(self, stamp_ns, currents):
        self.node.record_applied(stamp_ns, currents)


class _Controller:
    def __init__(self, node: ControllerNode, estimator: _Estimator):
        self.node, self.estimator = node, estimator

    def set_estimate(self, est, stamp_ns):
        self.node.set_estimate(est, stamp_ns)

    def step(self, now_ns):
        return self.node.step(now_ns)

    def applied_zero(self):
        self.node.applied_zero()

    def inhibit(self, reason):
        self.node.inhibit(reason)


class Stack:
    """Builds the nodes and wires the critical path (module docstring)."""

    def __init__(self, sim: bool, **node_kwargs):
        """``node_kwargs`` go to every node (e.g. ``context``)."""
        self.bridge = (SimBridgeNode if sim else CanBridgeNode)(subscribe=False, **node_kwargs)
        self.estimator = EstimatorNode(subscribe=False, **node_kwargs)
        self.controller = ControllerNode(subscribe=False, **node_kwargs)
        self.latest_estimate: tuple[int, object] | None = None  # (ROS stamp, strokes) for the planner
        self.planner = PlannerNode(estimates=lambda: self.latest_estimate, **node_kwargs)
        self.planner.reference_hooks.append(self.controller.take_reference)
        self._est = _Estimator(self.estimator)
        self.cycle = ControlCycle(self._est, _Controller(self.controller, self._est))
        ts = self.bridge.params.config.sample_time_s
        self.link = ControlLink(None, self.cycle, ts)  # the bridge exists once the node is configured
        self.bridge.sample_hooks.append(self.on_sample)
        self.bridge.timer_hooks.append(self.on_timer)
        self.bridge.timer_hooks.append(self.controller.watchdog)  # in the receive thread: no executor timer
        self.cycles = 0
        self.realtime = self._realtime()

    @property
    def nodes(self) -> list:
        return [self.bridge, self.estimator, self.controller, self.planner]

    def on_sample(self, sample, ros_stamp: int) -> None:
        """One PLC cycle, in the bridge's receive thread: EKF -> MPC -> command frame
        (:class:`~excavator_control.can.link.ControlLink`, as ``excavator-faults`` runs it), then the topics."""
        mono = int(sample.stamp * NS)
        self._est.ros_stamp = ros_stamp
        self.link.bridge = self.bridge.bridge if self.bridge.active else None
        if self.link.bridge is None:
            self.controller.inhibit("can_bridge not active")
        out = self.link.compute(sample, time.monotonic_ns)  # read under the link's lock
        c = out.control
        if c is not None:
            if self.link.bridge is None:
                self.cycle.not_applied()  # the bridge is not forwarding: the zero it sends is what applies
            else:
                self.link.send(out, sample, self.controller.loop.last_error if self.controller.loop else "")
                self.bridge.cmd_rate.add(time.monotonic())
        latency_ms = (time.monotonic_ns() - mono) / 1e6
        if out.estimate is not None:
            self.latest_estimate = (ros_stamp, out.estimate[:, 0].copy())  # one assignment: thread-safe
        self.estimator.publish(out.estimate, ros_stamp)  # observers and bags, after the frame went out
        if c is None:  # controller inactive: nothing commanded (the bridge keeps sending zero)
            return
        self.controller.publish_tick(c, ros_stamp, latency_ms)
        self.cycles += 1
        if self.cycles % GC_EVERY == 0:
            gc.collect(0)  # between cycles: the next sample is most of a period away

    def on_timer(self) -> None:
        """Every Ts (the bridge's keep-alive, receive thread): an overdue sample runs the cycle on the EKF's
        prediction (:meth:`~excavator_control.can.link.ControlLink.on_timer`), up to two in a row."""
        bridge = self.bridge.bridge if self.bridge.active else None
        if bridge is None or self.link.bridge is None:
            return
        ros_stamp = self.bridge.clocks.ros_ns()
        self._est.ros_stamp = ros_stamp
        out = self.link.on_timer(bridge.clock(), time.monotonic_ns,
                                 self.controller.loop.last_error if self.controller.loop else "")
        if out is None or out.cycle.control is None:
            return
        if out.cycle.estimate is not None:  # the EKF's prediction: the newest estimate there is
            self.latest_estimate = (ros_stamp, out.cycle.estimate[:, 0].copy())
        self.estimator.publish(out.cycle.estimate, ros_stamp)
        self.controller.publish_tick(out.cycle.control, ros_stamp, float("nan"))

    def _realtime(self) -> dict:
        """Apply the bridge's real-time parameters; report what took effect."""
        log = self.bridge.get_logger()
        out = {"cpu_affinity": "all"}
        cpus = list(self.bridge.params.config.bridge.cpu_affinity)
        if cpus:
            try:
                os.sched_setaffinity(0, cpus)
                out["cpu_affinity"] = ",".join(map(str, cpus))
            except (OSError, ValueError) as e:
                log.warning(f"cpu_affinity {cpus} not applied ({e}); running on every CPU")
        return out

    def start(self, activate: bool) -> None:
        """Configure and activate in dependency order (:func:`start_frozen`)."""
        start_frozen((self.bridge, self.planner, self.controller), (self.bridge, self.controller, self.planner),
                     activate)


def start_frozen(configure_order, activate_order, activate: bool) -> None:
    """Configure ``configure_order``, freeze what start-up allocated (the collector then only walks what the
    cycles allocate), then activate ``activate_order`` (``activate`` False: collect and freeze only). The
    full collection takes ~90 ms here: after the bridge's enable it would stall the receive and
    simulated-PLC threads past sensor_timeout_s (a latched stop before the run)."""
    if activate:
        for node in configure_order:
            node.trigger_configure()
    gc.collect()
    gc.freeze()
    if activate:
        for node in activate_order:
            node.trigger_activate()


def _args(argv):
    ap = argparse.ArgumentParser(prog="stack", description=__doc__.splitlines()[0])
    ap.add_argument("--no-activate", action="store_true", help="leave the lifecycle nodes unconfigured")
    return ap.parse_args(remove_ros_args(argv)[1:])


def _main(sim: bool, args=None) -> int:
    opts = _args(sys.argv if args is None else args)
    holder: dict = {}

    def build():
        holder["stack"] = Stack(sim)
        return holder["stack"].nodes

    return run_main(build, args, name="sim_stack" if sim else "stack",
                    after_start=lambda nodes: holder["stack"].start(not opts.no_activate))


def main(args=None) -> int:
    return _main(False, args)


def sim_main(args=None) -> int:
    return _main(True, args)
