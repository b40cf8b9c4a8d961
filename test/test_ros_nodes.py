"""The ROS 2 nodes with real rclpy, in this process (skipped where ROS 2 is not installed).

Run with ROS 2 Jazzy sourced (``source /opt/ros/jazzy/setup.bash``; .ci/run does it). Every wait is
on messages or service futures with a timeout; each test uses its own rclpy context and a random
ROS domain so parallel runs on one machine do not see each other.
"""
import os
import random
import threading
import time

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy", reason="ROS 2 (rclpy) is not available: source /opt/ros/jazzy/setup.bash")
pytest.importorskip("lifecycle_msgs", reason="ROS 2 lifecycle_msgs is not available")

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus  # noqa: E402
from lifecycle_msgs.msg import Transition  # noqa: E402
from rcl_interfaces.msg import Log  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.signals import SignalHandlerOptions  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_msgs.msg import Float64MultiArray  # noqa: E402
from trajectory_msgs.msg import JointTrajectory  # noqa: E402

from excavator_control.analysis.metrics import rate_from_stamps  # noqa: E402
from excavator_control.control.reference import NS  # noqa: E402
from excavator_control.identification.excitation import REASONS  # noqa: E402
from excavator_control.interfaces import messages as m  # noqa: E402
from excavator_control.interfaces import topics as tp  # noqa: E402
from excavator_control.params import JOINTS  # noqa: E402
from excavator_control.ros.qos import publisher_qos  # noqa: E402
from excavator_control.ros.runtime import to_msg  # noqa: E402
from excavator_control.ros.testing import TopicRecorder, change_state, set_parameters, trigger  # noqa: E402

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")


class Ros:
    """One rclpy context, an executor spinning on a thread, and a helper node."""

    def __init__(self, args=()):
        self.context = rclpy.context.Context()
        rclpy.init(context=self.context, args=["x", *args], domain_id=random.randint(1, 100),
                   signal_handler_options=SignalHandlerOptions.NO)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.helper = Node("test_helper", context=self.context)
        self.nodes = [self.helper]
        self.executor.add_node(self.helper)
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self):
        try:
            self.executor.spin()
        except Exception:  # context shut down
            pass

    def add(self, node):
        self.nodes.append(node)
        self.executor.add_node(node)
        return node

    def record(self, msg_type, topic, qos=None):
        return TopicRecorder(self.helper, msg_type, topic, qos)

    def now(self) -> int:
        return int(self.helper.get_clock().now().nanoseconds)

    def close(self):
        for n in reversed(self.nodes):
            close = getattr(n, "close", None)
            if close is not None:
                close()
        self.executor.shutdown(timeout_sec=2.0)
        for n in self.nodes:
            n.destroy_node()
        rclpy.shutdown(context=self.context)
        self.thread.join(timeout=5.0)


@pytest.fixture()
def ros():
    r = Ros()
    yield r
    r.close()


def channel():
    return f"test_{os.getpid()}_{random.randint(0, 1 << 30)}"


def publish_trajectory(ros, ref, start_ns):
    pub = ros.helper.create_publisher(JointTrajectory, tp.REFERENCE_TRAJECTORY, publisher_qos(tp.REFERENCE_TRAJECTORY))
    pub.publish(to_msg(JointTrajectory, m.joint_trajectory_fields(ref, start_ns)))
    return pub


class FakeEstimator:
    """Publishes a state estimate at the reference (minus an offset) every Ts from the helper node."""

    def __init__(self, ros, ref, start_ns, offset=0.0):
        self.ros, self.ref, self.start_ns, self.offset = ros, ref, start_ns, offset
        self.pub = ros.helper.create_publisher(JointState, tp.STATE_ESTIMATE, publisher_qos(tp.STATE_ESTIMATE))
        self.enabled = True
        self.timer = ros.helper.create_timer(0.01, self._tick)

    def _tick(self):
        if not self.enabled:
            return
        now = self.ros.now()
        k = min(max(0, (now - self.start_ns) // 10_000_000), len(self.ref) - 1)
        est = np.column_stack([self.ref.strokes[k] - self.offset, np.zeros(3), np.zeros(3)])
        self.pub.publish(to_msg(JointState, m.state_estimate_fields(now, JOINTS, est)))


def by_stamp(items):
    """{stamp: strokes} of recorded JointState messages."""
    return {m.header_stamp_ns(msg): m.strokes_from_joint_state(msg, JOINTS) for _, msg in items}


def currents(msg):
    return m.efforts(msg, JOINTS)


def diag_status(recorder, name, timeout=5.0, after=-1.0):
    """The newest DiagnosticStatus called ``name`` received after ``after`` (monotonic; waits for one)."""
    found = {}

    def pred(items):
        for t, msg in reversed(items):
            if t <= after:
                return False
            for s in msg.status:
                if s.name == name:
                    found["s"] = s
                    return True
        return False

    assert recorder.wait_for(pred, timeout), f"no diagnostics status {name!r}"
    s = found["s"]
    return s.level[0] if isinstance(s.level, bytes) else int(s.level), s.message, {kv.key: kv.value for kv in s.values}


# -- messages ------------------------------------------------------------------------------------
def test_the_fast_builders_give_the_messages_the_field_dicts_describe(cfg):
    from excavator_control.planning.planner import plan
    from excavator_control.ros.wire import LabelledArray, joint_state, joint_trajectory, status_array

    y, v, e = [0.1, 0.2, 0.3], [0.01, -0.02, 0.0], [1e6, 2e6, 3e6]
    fields = m.joint_state_fields(1_500_000_123, JOINTS, y, v, e)
    assert joint_state(1_500_000_123, JOINTS, y, v, e) == to_msg(JointState, fields)
    assert joint_state(7, JOINTS, effort=e) == to_msg(JointState, m.valve_command_fields(7, JOINTS, e))
    ch = np.arange(6.0)
    assert LabelledArray(m.chamber_labels(JOINTS)).msg(ch) == to_msg(Float64MultiArray,
                                                                     m.chamber_pressure_fields(JOINTS, ch))
    extra = {"latency_ms": 1.5, "path_s": 2.0, "rate": 1.0, "index": 200.0}
    fields = m.controller_status_fields(JOINTS, 0.8, [0, 1, 2], [0.1, 0.2, 0.3], "lmpc", 3, extra)
    values = [0.8, 1, 3, *extra.values(), 0, 0.1, 1, 0.2, 2, 0.3]
    assert status_array(JOINTS, list(extra)).msg(values) == to_msg(Float64MultiArray, fields)
    ref = plan(cfg)
    for stride in (1, m.TRAJECTORY_STRIDE):
        fields = m.joint_trajectory_fields(ref, 1_500_000_123, stride=stride)
        assert joint_trajectory(fields) == to_msg(JointTrajectory, fields)
    from geometry_msgs.msg import PointStamped
    from nav_msgs.msg import Path

    from excavator_control.ros.wire import path, point_stamped, tip_pose

    assert point_stamped(9, m.TIP_FRAME, 2.5, 0.0, -0.4) == to_msg(PointStamped, m.point_stamped_fields(
        9, m.TIP_FRAME, 2.5, 0.0, -0.4))
    tips, stamps = [[3.0, 0.5, -1.6], [2.2, -0.4, -2.9]], [1_000_000_001, 2_000_000_002]
    assert path(5, [tip_pose(ns, *tip) for ns, tip in zip(stamps, tips)]) == to_msg(Path, m.path_fields(
        5, tips, stamps))


# -- controller ----------------------------------------------------------------------------------
def test_controller_lifecycle_fail_safes_switch_and_parameters(ros, cfg):
    from excavator_control.planning.planner import plan
    from excavator_control.ros.nodes.controller import ControllerNode

    ctrl = ros.add(ControllerNode(context=ros.context))
    cmd = ros.record(JointState, tp.VALVE_COMMAND)
    status = ros.record(Float64MultiArray, tp.CONTROLLER_STATUS)
    reference = ros.record(JointState, tp.REFERENCE)
    diag = ros.record(DiagnosticArray, tp.DIAGNOSTICS)
    assert not cmd.wait_count(1, 0.3), "unconfigured controller must not command"

    assert change_state(ros.helper, "/controller", Transition.TRANSITION_CONFIGURE)
    assert not cmd.wait_count(1, 0.3), "configured but inactive: the lifecycle publisher stays silent"
    assert change_state(ros.helper, "/controller", Transition.TRANSITION_ACTIVATE)
    # active, no estimate: the watchdog ticks the loop, whose fail-safe sends zero current
    assert cmd.wait_count(5, 3.0)
    assert all(not currents(mm).any() for _, mm in cmd.snapshot())

    ref = plan(cfg)
    start = ros.now() + int(0.2 * NS)
    _pub = publish_trajectory(ros, ref, start)  # noqa: F841 - keep the latched publisher alive
    est = FakeEstimator(ros, ref, start, offset=0.003)
    t0 = time.monotonic()
    assert cmd.wait_for(lambda items: items[-1][0] - t0 > 2.5, 6.0)
    window = [(t, mm) for t, mm in cmd.since(t0 + 0.5)]
    rate = rate_from_stamps([t for t, _ in window])
    assert 85.0 <= rate <= 115.0, f"valve command rate {rate:.1f} Hz (one per estimate)"
    i = np.array([currents(mm) for _, mm in window])
    assert np.isfinite(i).all() and np.abs(i).max() > 0.0 and np.all(np.abs(i) <= 1.0)
    stamps = {m.header_stamp_ns(mm) for _, mm in window}
    assert len(stamps) > 0.9 * len(window), "each command carries the stamp of its estimate"
    assert reference.wait_count(50, 2.0), "the controller publishes the reference it tracks"

    # runtime switch: accepted, status u continuous within the delta-u limit, kind on the status
    before = len(status.snapshot())
    res = set_parameters(ros.helper, "/controller", {"controller_type": "lmpc"})
    assert res[0].successful, res[0].reason
    assert ctrl.loop.kind == "lmpc"
    assert status.wait_count(before + 30, 3.0)
    rows = [m.controller_status_values(mm, JOINTS) for _, mm in status.snapshot()[before - 30:]]
    u = np.array([r["u"] for r in rows])
    ok = np.array([r["reason"] == 0 for r in rows])
    ok = ok[1:] & ok[:-1]  # not across a fail-safe zero (a stale estimate on a loaded PC restarts from 0)
    du_max = np.array([cfg.cylinder(j).current_rate_max for j in JOINTS])
    assert ok.sum() > 20 and np.all(np.abs(np.diff(u, axis=0))[ok] <= du_max + 1e-9)
    assert rows[0]["kind"] == "anmpc" and rows[-1]["kind"] == "lmpc"
    assert diag.wait_for(lambda items: any(kv.key == "kind_running" and kv.value == "lmpc"
                                           for _, msg in items for s in msg.status for kv in s.values), 3.0)

    # refused changes: reason given, running controller untouched
    for bad, words in (({"controller_type": "pid"}, "anmpc"), ({"mpc.control_horizon": 50}, "prediction_horizon"),
                       ({"hydraulics.boom.dead_zone_ma": 250.0}, "read-only"), ({"mpc.boom.q": 50}, "type")):
        res = set_parameters(ros.helper, "/controller", bad)
        assert not res[0].successful and words in res[0].reason.lower() + res[0].reason, (bad, res[0].reason)
    assert ctrl.loop.kind == "lmpc" and ctrl.get_parameter("controller_type").value == "lmpc"

    # a valid tuning change rebuilds the solvers live
    res = set_parameters(ros.helper, "/controller", {"mpc.boom.q": 150.0})
    assert res[0].successful, res[0].reason
    assert ctrl.params.config.mpc.joints["boom"].q == 150.0 and ctrl.loop.mc.controllers["lmpc"][0].weights.q == 150.0

    # stale estimate -> zero current
    est.enabled = False
    t_stop = time.monotonic()
    assert cmd.wait_for(lambda items: items[-1][0] > t_stop + 0.1 and not currents(items[-1][1]).any(), 2.0)
    est.enabled = True
    assert cmd.wait_for(lambda items: currents(items[-1][1]).any(), 3.0)

    # deactivate -> zero current, then silence
    assert change_state(ros.helper, "/controller", Transition.TRANSITION_DEACTIVATE)
    t_deact = time.monotonic()
    assert cmd.wait_for(lambda items: not currents(items[-1][1]).any(), 1.0)
    assert not cmd.wait_for(lambda items: items[-1][0] > t_deact + 0.05, 0.3), "inactive controller kept commanding"
    assert change_state(ros.helper, "/controller", Transition.TRANSITION_CLEANUP)


def test_controller_takes_a_reference_by_call_and_ignores_its_topic_copy(ros, cfg):
    """The one-process stack's planner hands each reference over by a call before publishing it: the
    copy on the topic (same stamp) is ignored, also one the executor runs after a newer reference was
    taken (it must not undo it); a reference with a new stamp is taken; cleanup forgets the stamps."""
    from excavator_control.planning.planner import plan
    from excavator_control.ros.nodes.controller import ControllerNode
    from excavator_control.ros.wire import joint_trajectory

    ctrl = ros.add(ControllerNode(context=ros.context))
    ref = plan(cfg)
    a, b, c = (ros.now() + int(d * NS) for d in (1.0, 2.0, 3.0))

    def starts_at(traj, stamp):  # ROS stamp -> monotonic start (the two clocks are read a moment apart)
        return traj is not None and abs(traj.start_ns - ctrl.clocks.to_mono(stamp)) < 0.05 * NS

    def copy(stamp):
        return joint_trajectory(m.joint_trajectory_fields(ref, stamp, stride=m.TRAJECTORY_STRIDE))

    ctrl.take_reference(ref, a)  # unconfigured: nothing to take it
    assert change_state(ros.helper, "/controller", Transition.TRANSITION_CONFIGURE)
    ctrl.take_reference(ref, a)
    taken = ctrl.loop.trajectory
    assert starts_at(taken, a) and np.array_equal(taken.strokes, ref.strokes)
    ctrl._on_trajectory(copy(a))
    assert ctrl.loop.trajectory is taken, "the topic copy of a taken reference replaced it"
    ctrl.take_reference(None, b)  # stop
    assert ctrl.loop.trajectory is None
    ctrl._on_trajectory(copy(a))  # a late copy of the older one
    assert ctrl.loop.trajectory is None, "a late topic copy undid a newer reference"
    ctrl._on_trajectory(copy(c))  # not taken by a call (the multi-process layout): taken from the topic
    assert starts_at(ctrl.loop.trajectory, c)
    assert np.max(np.abs(ctrl.loop.trajectory.strokes - ref.strokes)) < 1e-6  # Hermite from every 5th sample
    assert change_state(ros.helper, "/controller", Transition.TRANSITION_CLEANUP)
    assert change_state(ros.helper, "/controller", Transition.TRANSITION_CONFIGURE)
    ctrl._on_trajectory(copy(a))  # after cleanup the latched reference is taken again
    assert starts_at(ctrl.loop.trajectory, a)


def test_a_shared_physical_key_cannot_diverge_between_nodes(ros):
    """The machine's keys are read-only in every node that reads them: the estimator cannot invert a
    different dead zone than the controller compensates."""
    from excavator_control.ros.nodes.controller import ControllerNode
    from excavator_control.ros.nodes.estimator import EstimatorNode

    est = ros.add(EstimatorNode(context=ros.context))
    ros.add(ControllerNode(context=ros.context))
    for node in ("/estimator", "/controller"):
        res = set_parameters(ros.helper, node, {"hydraulics.boom.dead_zone_ma": 250.0})
        assert not res[0].successful and "read-only" in res[0].reason, (node, res[0].reason)
    assert est.params.config.model.cylinder("boom").dead_zone == pytest.approx(0.3)
    # tuning has one owner: the estimator owns ekf.*, live
    res = set_parameters(ros.helper, "/estimator", {"ekf.boom.disturbance_std_pa": 1.0e5})
    assert res[0].successful, res[0].reason
    assert est.loop.est.filters[0].noise.disturbance_std == 1.0e5
    assert not est.has_parameter("mpc.boom.q") and not est.has_parameter("controller_type")


# -- bridge + simulated PLC ----------------------------------------------------------------------
def test_bridge_and_simulated_plc_on_a_virtual_bus(ros, cfg):
    from excavator_control.ros.nodes.can_bridge import SimBridgeNode

    bus = [Parameter("interface", value="virtual"), Parameter("channel", value=channel())]
    bridge = ros.add(SimBridgeNode(context=ros.context, parameter_overrides=bus))
    plc = bridge.plc
    states = ros.record(JointState, tp.CYLINDER_STATES)
    chambers = ros.record(Float64MultiArray, tp.CHAMBER_PRESSURES)
    diag = ros.record(DiagnosticArray, tp.DIAGNOSTICS)
    assert change_state(ros.helper, "/can_bridge", Transition.TRANSITION_CONFIGURE)
    assert states.wait_count(50, 5.0), "no cylinder states from the bridge"
    msg = states.last
    assert list(msg.name) == list(JOINTS) and len(msg.position) == 3 and len(msg.effort) == 3 and not msg.velocity
    y0 = np.array(msg.position)
    assert np.allclose(y0, plc.plant.state[:, 0], atol=2e-3)
    assert list(m.float64_array_groups(chambers.last)) == m.chamber_labels(JOINTS)
    every = bridge.params["chamber_pressures_every"]
    n_states, n_chambers = len(states.snapshot()), len(chambers.snapshot())
    assert every == 10 and 1 <= n_chambers <= n_states // every + 1, (n_states, n_chambers)  # observers: 10 Hz
    rate = rate_from_stamps([t for t, _ in states.snapshot()[-50:]])
    assert 80 <= rate <= 120, f"cylinder state rate {rate:.1f} Hz"

    pub = ros.helper.create_publisher(JointState, tp.VALVE_COMMAND, publisher_qos(tp.VALVE_COMMAND))
    age = {"s": 0.0}

    def send():
        pub.publish(to_msg(JointState, m.valve_command_fields(ros.now() - int(age["s"] * NS), JOINTS,
                                                              [0.6, 0.0, 0.0])))

    timer = ros.helper.create_timer(0.01, send)
    # inactive: commands are not forwarded
    n0 = len(states.snapshot())
    assert states.wait_count(n0 + 30, 3.0)
    assert plc.sim.stats["rx_commands"] > 0 and not np.any(plc.sim.last.valves), "inactive bridge moved the valves"
    assert np.allclose(states.last.position, y0, atol=1e-3)

    # active, and the commands are stamped 0.1 s ago (a backlog): they never reach the bus
    age["s"] = 0.1
    n1 = bridge.counts["stale_commands"]
    rosout = ros.record(Log, "/rosout")
    assert change_state(ros.helper, "/can_bridge", Transition.TRANSITION_ACTIVATE)
    # the CAN layer's own messages go through the node's logger, so they reach /rosout (and bags, rqt_console)
    assert rosout.wait_for(lambda items: any(msg.name == "can_bridge" and msg.msg == "CAN bridge enabled"
                                             for _, msg in items), 3.0), "CanBridge's log is not on /rosout"
    assert states.wait_count(len(states.snapshot()) + 30, 3.0)
    assert bridge.counts["stale_commands"] > n1 + 10 and not np.any(plc.sim.last.valves), "a stale command moved"
    assert np.allclose(states.last.position, y0, atol=1e-3)
    age["s"] = 0.0
    assert states.wait_for(lambda items: np.array(items[-1][1].position)[0] > y0[0] + 0.005, 5.0), \
        "boom did not extend under +0.6 A"
    level, message, kv = diag_status(diag, "can_bridge: can_bridge", after=time.monotonic())
    assert kv["health.output"] == "active" and "rejected.bad_crc" in kv

    assert change_state(ros.helper, "/can_bridge", Transition.TRANSITION_DEACTIVATE)
    n2 = plc.sim.stats["ticks"]
    assert states.wait_count(len(states.snapshot()) + 5, 2.0)
    assert plc.sim.stats["ticks"] > n2 and not np.any(plc.sim.last.valves), "deactivated bridge left current on"
    ros.helper.destroy_timer(timer)
    level, message, kv = diag_status(diag, "can_bridge: plc_sim")
    assert level in (0, 1) and "stats.ticks" in kv


# -- estimator -----------------------------------------------------------------------------------
def test_estimator_follows_cylinder_states_and_flags_staleness(ros, cfg):
    from excavator_control.ros.nodes.estimator import EstimatorNode

    est_node = ros.add(EstimatorNode(context=ros.context))
    est = ros.record(JointState, tp.STATE_ESTIMATE)
    dist = ros.record(JointState, tp.DISTURBANCE_ESTIMATE)
    diag = ros.record(DiagnosticArray, tp.DIAGNOSTICS)
    pub = ros.helper.create_publisher(JointState, tp.CYLINDER_STATES, publisher_qos(tp.CYLINDER_STATES))
    y = np.array([0.2, 0.15, 0.1])
    p = np.array([1e6, 2e6, 1.5e6])
    sent = []

    def tick():
        stamp = ros.now()
        sent.append(stamp)
        pub.publish(to_msg(JointState, m.cylinder_state_fields(stamp, JOINTS, y, p)))

    timer = ros.helper.create_timer(0.01, tick)
    assert est.wait_count(30, 5.0)
    msg = est.last
    assert m.header_stamp_ns(msg) in sent, "the estimate carries the measurement's stamp"
    e = m.estimate_from_joint_state(msg, JOINTS)
    assert np.allclose(e[:, 0], y, atol=1e-3) and np.allclose(e[:, 2], p, rtol=0.05)
    assert dist.wait_count(1, 1.0) and m.header_stamp_ns(dist.last) in sent and len(currents(dist.last)) == 3
    ros.helper.destroy_timer(timer)
    t_stop = time.monotonic()
    n = len(est.snapshot())
    assert diag.wait_for(lambda items: any(t > t_stop + 0.1 and s.name == "estimator: estimator" and s.level == b"\x03"
                                           for t, msg in items for s in msg.status), 3.0), "no STALE diagnostics"
    assert len(est.snapshot()) <= n + 1, "no estimate while the measurements are stale"
    assert est_node.stale_events >= 1


# -- view --------------------------------------------------------------------------------------------
def test_view_draws_each_measurement_and_tracked_reference_with_its_stamp(ros, cfg):
    from geometry_msgs.msg import PointStamped
    from nav_msgs.msg import Path

    from excavator_control.interfaces.urdf import robot_model
    from excavator_control.model.chain import tip_from_strokes
    from excavator_control.planning.planner import plan
    from excavator_control.ros.nodes.view import ViewNode

    ref = plan(cfg)
    robot = robot_model(cfg)
    view = ros.add(ViewNode(context=ros.context, parameter_overrides=[Parameter("trail_window_s", value=0.3)]))
    rec = {topic: ros.record(kind, topic) for topic, kind in (
        (tp.JOINT_STATES, JointState), (tp.REFERENCE_JOINT_STATES, JointState), (tp.TIP_MEASURED, PointStamped),
        (tp.TIP_REFERENCE, PointStamped), (tp.TIP_TRAIL, Path), (tp.TIP_PATH, Path))}
    cyl = ros.helper.create_publisher(JointState, tp.CYLINDER_STATES, publisher_qos(tp.CYLINDER_STATES))
    tracked = ros.helper.create_publisher(JointState, tp.REFERENCE, publisher_qos(tp.REFERENCE))
    start = ros.now()
    publish_trajectory(ros, ref, start)
    stamps = [start + k * 10_000_000 + (k % 3) * 1_000_000 for k in range(60)]  # 100 Hz with jitter
    measured = ref.strokes[:60] + 1e-3
    for k, stamp in enumerate(stamps):  # one at a time: each drawn before the next is sent
        y = [np.nan, *measured[k, 1:]] if k == 30 else measured[k]  # k = 30: part of the PLC cycle missing
        cyl.publish(to_msg(JointState, m.cylinder_state_fields(stamp, JOINTS, y, [])))
        tracked.publish(to_msg(JointState, m.reference_fields(stamp, JOINTS, ref.strokes[k], ref.stroke_velocities[k])))
        n = k + (k < 30)
        assert rec[tp.JOINT_STATES].wait_count(n, 2.0) and rec[tp.REFERENCE_JOINT_STATES].wait_count(k + 1, 2.0), k
    drawn = [k for k in range(60) if k != 30]
    joints = [msg for _, msg in rec[tp.JOINT_STATES].snapshot()]
    assert [m.header_stamp_ns(msg) for msg in joints] == [stamps[k] for k in drawn]
    assert all(list(msg.name) == list(robot.joint_names) for msg in joints)
    back = np.array([m.strokes_from_robot_joint_state(msg, robot) for msg in joints])
    assert np.max(np.abs(back - measured[drawn])) < 1e-9
    assert rec[tp.TIP_MEASURED].wait_count(59, 2.0) and rec[tp.TIP_REFERENCE].wait_count(60, 2.0)
    tip = np.array([m.point_from_point_stamped(msg) for _, msg in rec[tp.TIP_MEASURED].snapshot()])
    assert np.max(np.abs(tip[:, [0, 2]] - tip_from_strokes(measured[drawn], cfg)[:, :2])) < 1e-12
    assert np.all(tip[:, 1] == 0.0)
    tip_ref = np.array([m.point_from_point_stamped(msg) for _, msg in rec[tp.TIP_REFERENCE].snapshot()])
    assert np.max(np.abs(tip_ref[:, [0, 2]] - tip_from_strokes(ref.strokes[:60], cfg)[:, :2])) < 1e-12
    ref_back = [m.strokes_from_robot_joint_state(msg, robot) for _, msg in rec[tp.REFERENCE_JOINT_STATES].snapshot()]
    assert np.max(np.abs(np.array(ref_back) - ref.strokes[:60])) < 1e-9
    # the trail: one point per 0.1 s slot of measurement time, the last 0.3 s, re-sent when a point is added
    kept = [k for i, k in enumerate(drawn) if i == 0 or stamps[k] // 10**8 != stamps[drawn[i - 1]] // 10**8]
    assert len(kept) in (6, 7)  # 0.6 s of samples
    assert rec[tp.TIP_TRAIL].wait_count(len(kept), 2.0)
    trails = [msg for _, msg in rec[tp.TIP_TRAIL].snapshot()]
    assert [m.header_stamp_ns(t) for t in trails] == [stamps[k] for k in kept]
    last = [k for k in kept if stamps[k] >= stamps[kept[-1]] - 300_000_000]
    assert [m.header_stamp_ns(ps) for ps in trails[-1].poses] == [stamps[k] for k in last]
    assert np.max(np.abs(m.path_tips(trails[-1]) - tip_from_strokes(measured[last], cfg))) < 1e-12
    # the planned path, pose k stamped when the reference gets there
    assert rec[tp.TIP_PATH].wait_count(1, 2.0)
    planned = rec[tp.TIP_PATH].last
    assert len(planned.poses) == len(ref) and m.header_stamp_ns(planned) == start
    assert np.max(np.abs(m.path_tips(planned) - tip_from_strokes(ref.strokes, cfg))) < 1e-12
    assert m.header_stamp_ns(planned.poses[-1]) == start + round(ref.t[-1] * 1e9)
    late = ros.record(Path, tp.TIP_PATH)  # transient local: a late RViz still gets it
    assert late.wait_count(1, 3.0) and len(late.last.poses) == len(ref)
    assert view.counts["nan_measurements"] == 1 and view.counts["skipped_measurements"] == 0
    cyl.publish(to_msg(JointState, m.cylinder_state_fields(stamps[-1], ["boom", "arm"], [0.1, 0.1], [])))
    cyl.publish(to_msg(JointState, m.cylinder_state_fields(stamps[-1] + 10**7, JOINTS, measured[-1], [])))
    assert rec[tp.JOINT_STATES].wait_count(60, 2.0)  # in order: the unreadable one was handled before
    assert view.counts["skipped_measurements"] == 1 and len(rec[tp.JOINT_STATES].snapshot()) == 60
    # a trail period longer than the window is refused; a good one applies
    assert not set_parameters(ros.helper, "/view", {"trail_period_s": 1.0})[0].successful
    assert set_parameters(ros.helper, "/view", {"trail_period_s": 0.05})[0].successful
    assert view.trail.period_ns == 50_000_000


# -- planner -------------------------------------------------------------------------------------
def test_planner_lifecycle_services_and_late_joiner(ros, cfg):
    from excavator_control.ros.nodes.planner import PlannerNode

    planner = ros.add(PlannerNode(context=ros.context, parameter_overrides=[
        Parameter("autostart", value=False), Parameter("start_delay_s", value=0.2)]))
    res = trigger(ros.helper, "/planner/start")
    assert not res.success and "not active" in res.message
    assert change_state(ros.helper, "/planner", Transition.TRANSITION_CONFIGURE)
    assert change_state(ros.helper, "/planner", Transition.TRANSITION_ACTIVATE)
    t_call = ros.now()
    res = trigger(ros.helper, "/planner/start")
    assert res.success, res.message
    late = ros.record(JointTrajectory, tp.REFERENCE_TRAJECTORY)  # subscribes after the publication
    assert late.wait_count(1, 3.0), "transient local: a late subscriber gets the trajectory"
    traj = late.last
    start = m.header_stamp_ns(traj)
    assert abs(start - (t_call + 0.2 * NS)) < 0.2 * NS
    _, t, strokes, _ = m.trajectory_arrays(traj, JOINTS)
    knots = m.knots(len(planner.ref), m.TRAJECTORY_STRIDE)  # every 5th sample and the last, with velocities
    assert len(t) == len(knots) < len(planner.ref) / 4 and np.allclose(strokes, planner.ref.strokes[knots])
    assert trigger(ros.helper, "/planner/stop").success
    assert late.wait_for(lambda items: len(items[-1][1].points) == 0, 2.0), "stop publishes an empty trajectory"


def test_planner_fails_configure_on_an_infeasible_trajectory(ros, tmp_path):
    from excavator_control.ros.nodes.planner import PlannerNode

    fast = tmp_path / "too_fast.yaml"
    fast.write_text("waypoints:\n  - {t: 0.0, x: 3.05, z: 0.5, psi: -1.6}\n  - {t: 0.5, x: 2.2, z: -0.4, psi: -2.9}\n")
    planner = ros.add(PlannerNode(context=ros.context, parameter_overrides=[Parameter("trajectory_file",
                                                                                      value=str(fast))]))
    assert not change_state(ros.helper, "/planner", Transition.TRANSITION_CONFIGURE)
    assert planner.ref is None


class EstimateSource:
    """Publishes a state estimate at ``strokes`` every Ts, stamped ``lag_s`` before now, from the helper;
    ``planner_got`` waits until the planner received one stamped at least ``lag_s`` before it arrived."""

    def __init__(self, ros, planner, strokes):
        self.ros, self.strokes, self.lag_s = ros, np.asarray(strokes, float), 0.0
        self.cond, self.received = threading.Condition(), []
        on_estimate = planner._on_estimate  # wrapped before activate, which subscribes it

        def seen(msg):
            on_estimate(msg)
            with self.cond:
                self.received.append((ros.now() - m.header_stamp_ns(msg)) / NS)
                self.cond.notify_all()
        planner._on_estimate = seen
        self.pub = ros.helper.create_publisher(JointState, tp.STATE_ESTIMATE, publisher_qos(tp.STATE_ESTIMATE))
        self.timer = None

    def start(self):
        self.timer = self.ros.helper.create_timer(0.01, self._tick)

    def _tick(self):
        est = np.column_stack([self.strokes, np.zeros(3), np.zeros(3)])
        stamp = self.ros.now() - int(self.lag_s * NS)
        self.pub.publish(to_msg(JointState, m.state_estimate_fields(stamp, JOINTS, est)))

    def planner_got(self, timeout=5.0) -> bool:
        with self.cond:
            n = len(self.received)
            return self.cond.wait_for(lambda: any(age >= self.lag_s for age in self.received[n:]), timeout)


def test_planner_takes_a_new_path_at_runtime_from_the_estimate_or_refuses_it(ros, cfg, tmp_path):
    from excavator_control.planning.planner import plan
    from excavator_control.ros.nodes.planner import PlannerNode

    good, far = tmp_path / "new.yaml", tmp_path / "far.yaml"
    good.write_text("waypoints:\n  - {t: 0.0, x: 2.9, z: 0.3, psi: -1.9}\n  - {t: 3.0, x: 2.65, z: 0.45, psi: -2.2}\n"
                    "  - {t: 6.0, x: 2.4, z: 0.6, psi: -2.5}\n")
    far.write_text("waypoints:\n  - {t: 0.0, x: 3.0, z: 0.6, psi: -1.6}\n  - {t: 4.0, x: 5.0, z: -0.4, psi: -1.9}\n")
    planner = ros.add(PlannerNode(context=ros.context, parameter_overrides=[
        Parameter("autostart", value=False), Parameter("start_delay_s", value=0.2)]))

    def set_file(path):
        return set_parameters(ros.helper, "/planner", {"trajectory_file": str(path)})[0]

    r = set_file(far)  # unconfigured: validated as at configure
    assert not r.successful and "waypoint 1" in r.reason and "unreachable" in r.reason, r.reason
    assert planner.params["trajectory_file"] == ""
    pose = plan(cfg).strokes[400]
    est = EstimateSource(ros, planner, pose)
    traj = ros.record(JointTrajectory, tp.REFERENCE_TRAJECTORY)
    assert change_state(ros.helper, "/planner", Transition.TRANSITION_CONFIGURE)
    assert change_state(ros.helper, "/planner", Transition.TRANSITION_ACTIVATE)
    assert trigger(ros.helper, "/planner/start").success
    assert traj.wait_count(1, 3.0)

    r = set_file(good)  # running, but no estimate yet
    assert not r.successful and "no state estimate received" in r.reason, r.reason
    est.start()
    assert est.planner_got()
    t_call = ros.now()
    r = set_file(good)
    assert r.successful, r.reason
    assert traj.wait_count(2, 3.0), "an accepted path is published at once"
    msg = traj.last
    stamp = m.header_stamp_ns(msg)
    assert t_call <= stamp <= ros.now(), "stamped now: no start delay"
    _, t, strokes, _ = m.trajectory_arrays(msg, JOINTS)
    assert np.max(np.abs(strokes[0] - pose)) < 1e-6, "it starts at the estimated strokes"
    assert planner.path == str(good) and planner.start_ns == stamp
    assert len(t) == len(m.knots(len(planner.ref), m.TRAJECTORY_STRIDE))

    r = set_file(far)  # refused: the old path goes on untouched
    assert not r.successful and "waypoint 1" in r.reason and "unreachable" in r.reason, r.reason
    assert planner.get_parameter("trajectory_file").value == str(good) and planner.start_ns == stamp
    assert not traj.wait_count(3, 0.3), "nothing published for a refused path"

    est.lag_s = 0.5  # the estimator stalls: only old estimates
    assert est.planner_got()
    r = set_file(good)
    assert not r.successful and "s old" in r.reason and "allowed less than 0.2 s" in r.reason, r.reason

    assert trigger(ros.helper, "/planner/stop").success  # idle: validated, and ~/start re-plans the file
    assert traj.wait_count(3, 2.0)
    r = set_file("")
    assert r.successful, r.reason
    t_call = ros.now()
    assert trigger(ros.helper, "/planner/start").success
    assert traj.wait_count(4, 3.0)
    assert len(traj.last.points) == len(m.knots(len(plan(cfg)), m.TRAJECTORY_STRIDE))
    assert m.header_stamp_ns(traj.last) >= t_call + 0.2 * NS
    assert planner.changes == 1 and planner.refusals == 4


# -- the one-process stack -------------------------------------------------------------------------
def test_the_one_process_stack_runs_the_cycle_in_the_receive_thread(cfg):
    """sample -> EKF -> MPC -> frame by direct calls: commands follow samples, with their stamps."""
    from excavator_control.ros.stack import Stack

    ch = channel()
    ros = Ros(["--ros-args", "-p", "can_bridge:interface:=virtual", "-p", f"can_bridge:channel:={ch}",
               "-p", "planner:start_delay_s:=0.5"])
    try:
        cmd = ros.record(JointState, tp.VALVE_COMMAND)
        est = ros.record(JointState, tp.STATE_ESTIMATE)
        status = ros.record(Float64MultiArray, tp.CONTROLLER_STATUS)
        st = Stack(sim=True, context=ros.context)
        copies, cond = [], threading.Condition()
        on_trajectory = st.controller._on_trajectory  # wrapped before configure, which subscribes it

        def seen(msg):
            on_trajectory(msg)
            with cond:
                copies.append((m.header_stamp_ns(msg), st.controller.loop.trajectory))
                cond.notify_all()
        st.controller._on_trajectory = seen
        for n in st.nodes:
            ros.add(n)
        st.start(True)
        assert status.wait_for(lambda items: any(m.controller_status_values(mm, JOINTS)["reason"] == 0 and
                                                 m.controller_status_values(mm, JOINTS)["path_s"] > 1.0
                                                 for _, mm in items[-5:]), 20.0), "the trajectory did not run"
        assert st.cycles > 100 and st.controller.loop.counters["ok"] > 100
        rows = [m.controller_status_values(mm, JOINTS) for _, mm in status.snapshot()[-100:]]
        lat = np.array([r["latency_ms"] for r in rows])
        lat = lat[np.isfinite(lat)]  # a cycle run on the prediction (an overdue sample) has no sample latency
        assert len(lat) >= 90 and np.median(lat) < 10.0, f"sample -> frame latency {np.median(lat)} ms, {len(lat)}"
        c_stamps = {m.header_stamp_ns(mm) for _, mm in cmd.snapshot()[-50:]}
        e_stamps = {m.header_stamp_ns(mm) for _, mm in est.snapshot()}
        assert len(c_stamps & e_stamps) > 40, "each command carries the stamp of the sample it was computed from"
        assert not st.estimator.has_parameter("mpc.boom.q")

        # a runtime path: planned from the stack's newest estimate, handed to the controller by a call
        from excavator_control.params.files import package_share

        new = package_share("config", "trajectories", "grading_pass.yaml")
        res = set_parameters(ros.helper, "/planner", {"trajectory_file": str(new)})[0]
        assert res.successful, res.reason
        taken = st.controller.loop.trajectory
        stamp = st.planner.start_ns
        assert np.array_equal(taken.strokes, st.planner.ref.strokes), "the controller runs the full reference"
        assert est.wait_for(lambda items: any(np.max(np.abs(y - taken.strokes[0])) < 1e-9  # its message may
                                              for y in by_stamp(items).values()), 2.0), \
            "the new path starts at an estimate the stack published"  # still be on its way to this subscriber
        with cond:  # its topic copy, when the executor delivers it, changes nothing
            assert cond.wait_for(lambda: any(s == stamp for s, _ in copies), 5.0)
        assert st.controller.loop.trajectory is taken
        assert status.wait_for(lambda items: m.controller_status_values(items[-1][1], JOINTS)["path_s"] < 1.0
                               and m.controller_status_stamp_ns(items[-1][1]) > stamp, 5.0), "the new path runs"
    finally:
        ros.close()


# -- the identification experiment -----------------------------------------------------------------
class FakeBridge:
    """Publishes /excavator/cylinder_states every Ts (the held pose, the moving joint following the last
    command's sign) and /excavator/safety (latched) from the helper node: the node's logic without a PLC."""

    def __init__(self, ros, pose):
        self.ros, self.y = ros, np.array(pose, dtype=float)
        self.pub = ros.helper.create_publisher(JointState, tp.CYLINDER_STATES, publisher_qos(tp.CYLINDER_STATES))
        self.safety = ros.helper.create_publisher(DiagnosticStatus, tp.SAFETY, publisher_qos(tp.SAFETY))
        self.cmd = ros.record(JointState, tp.VALVE_COMMAND)
        self.sent: list[int] = []
        self.set_safety(1, "not enabled")
        self.timer = ros.helper.create_timer(0.01, self._tick)

    def set_safety(self, level, message):
        self.safety.publish(to_msg(DiagnosticStatus, m.diagnostic_status_fields("can_bridge/safety", level, message)))

    def _tick(self):
        last = self.cmd.last
        if last is not None:
            self.y[0] += 1e-4 * np.sign(currents(last)[0])  # 10 mm/s while the boom is driven
        stamp = self.ros.now()
        self.sent.append(stamp)
        self.pub.publish(to_msg(JointState, m.cylinder_state_fields(stamp, JOINTS, self.y, np.zeros(3))))


def test_excite_waits_for_the_bridge_sends_in_order_with_the_measurements_stamp_and_every_end_is_zero(ros, cfg):
    """Armed before the bridge passes commands it sends only zero; then each reference follows the command of
    its measurement's stamp; the run ends done (references stop after the tail); a re-armed run ends on a
    safety stop of the bridge; activation is refused beside another commander; bad values are refused."""
    from excavator_control.identification.simulate import default_pose
    from excavator_control.ros.nodes.excite import ExciteNode

    excite = ros.add(ExciteNode(context=ros.context, parameter_overrides=[
        Parameter("duration_s", value=2.0), Parameter("start_delay_s", value=0.2), Parameter("tail_s", value=0.3)]))
    order = []
    for pub, what in ((excite.topics.cmd, "cmd"), (excite.topics.ref, "ref")):
        def wrap(msg, _publish=pub.publish, _what=what):
            order.append((_what, m.header_stamp_ns(msg)))
            _publish(msg)
        pub.publish = wrap
    pose = default_pose(cfg, "boom")
    fake = FakeBridge(ros, pose)
    cmd, ref = fake.cmd, ros.record(JointState, tp.REFERENCE)
    status = ros.record(Float64MultiArray, tp.CONTROLLER_STATUS)
    diag = ros.record(DiagnosticArray, tp.DIAGNOSTICS)

    assert change_state(ros.helper, "/excite", Transition.TRANSITION_CONFIGURE)
    assert not cmd.wait_count(1, 0.3), "configured but inactive: silent"
    assert change_state(ros.helper, "/excite", Transition.TRANSITION_ACTIVATE)
    assert cmd.wait_count(30, 5.0), "an armed experiment publishes (zero) commands on each measurement"
    assert not any(currents(mm).any() for _, mm in cmd.snapshot()) and not ref.snapshot()
    assert excite.loop.state == "armed" and excite.loop.inhibited == "not enabled"
    level, message, kv = diag_status(diag, "excite: excite", after=time.monotonic())
    assert level == 1 and "armed" in message and kv["state"] == "armed"

    fake.set_safety(0, "commands pass")
    t_open = time.monotonic()
    assert ref.wait_count(1, 5.0), "the run did not start once the bridge passed commands"
    assert time.monotonic() - t_open >= 0.2, "the start waits start_delay_s after the gate opened"
    assert status.wait_for(lambda items: any(m.controller_status_values(mm, JOINTS)["excitation_reason"]
                                             == REASONS.index("done") for _, mm in items[-3:]), 10.0)
    assert excite.loop.state == "done"
    assert cmd.wait_count(len(cmd.snapshot()) + 50, 3.0), "a finished run keeps sending zero"
    n_ref = len(ref.snapshot())
    assert cmd.wait_count(len(cmd.snapshot()) + 30, 3.0)
    # 2 s of run + 0.3 s of tail, one reference per measurement: in time (a loaded machine delivers fewer)
    stamps = [m.header_stamp_ns(mm) for _, mm in ref.snapshot()]
    span = (stamps[-1] - stamps[0]) / 1e9
    assert len(ref.snapshot()) == n_ref <= 240 and 2.2 <= span <= 2.4, f"{n_ref} references over {span:.3f} s"
    assert not currents(cmd.last).any()
    seen = set()
    for what, stamp in order:
        if what == "cmd":
            seen.add(stamp)
        else:
            assert stamp in seen, "a reference went out before the command of its measurement"
    ref_stamps = [m.header_stamp_ns(mm) for _, mm in ref.snapshot()]
    assert set(ref_stamps) <= set(fake.sent), "the references carry the measurements' stamps"
    held = np.array(ref.snapshot()[0][1].position)
    assert np.allclose(held, pose, atol=1e-3) and not any(ref.last.velocity)
    i = np.array([currents(mm) for _, mm in cmd.snapshot()])
    assert np.abs(i[:, 0]).max() > cfg.cylinder("boom").dead_zone, "the boom was excited"
    rows = [m.controller_status_values(mm, JOINTS) for _, mm in status.snapshot()]
    as_controller = {(r["excitation_reason"], r["reason"]) for r in rows}
    assert (REASONS.index("done"), 1.0) in as_controller, "a finished run is 'no_trajectory': the bridge stays enabled"
    assert (REASONS.index("safety_stop"), 8.0) in as_controller and (0.0, 0.0) in as_controller
    level, message, _ = diag_status(diag, "excite: excite", after=time.monotonic())
    assert level == 0 and message.startswith("done")

    # re-armed, the bridge's safety stop ends the run: zero, latched until re-armed
    assert change_state(ros.helper, "/excite", Transition.TRANSITION_DEACTIVATE)
    assert change_state(ros.helper, "/excite", Transition.TRANSITION_ACTIVATE)
    n_ref = len(ref.snapshot())
    assert ref.wait_count(n_ref + 30, 5.0) and excite.loop.state == "running"
    fake.set_safety(2, "safety stop: test_fault")
    assert status.wait_for(lambda items: m.controller_status_values(items[-1][1], JOINTS)["excitation_reason"]
                           == REASONS.index("stopped"), 3.0)
    assert "test_fault" in excite.loop.latched[1] and not currents(cmd.last).any()
    fake.set_safety(0, "commands pass")
    assert cmd.wait_count(len(cmd.snapshot()) + 30, 3.0) and excite.loop.state == "stopped"
    assert not any(currents(mm).any() for _, mm in cmd.snapshot()[-30:]), "re-enabled: still zero until re-armed"

    # stale measurements: zero, and the status carries the controller's latching reason for the bridge
    ros.helper.destroy_timer(fake.timer)
    assert change_state(ros.helper, "/excite", Transition.TRANSITION_DEACTIVATE)
    assert change_state(ros.helper, "/excite", Transition.TRANSITION_ACTIVATE)
    assert status.wait_for(lambda items: m.controller_status_values(items[-1][1], JOINTS)["reason"]
                           == 3.0, 3.0), "stale_measurement is reported as stale_estimate (latching)"

    # the MPC (any other commander) and the experiment never together
    assert change_state(ros.helper, "/excite", Transition.TRANSITION_DEACTIVATE)
    other = ros.helper.create_publisher(JointState, tp.VALVE_COMMAND, publisher_qos(tp.VALVE_COMMAND))
    deadline = time.monotonic() + 5.0
    while not excite.other_commanders() and time.monotonic() < deadline:
        diag.wait_count(len(diag.snapshot()) + 1, 0.5)  # the graph updates while traffic flows
    assert excite.other_commanders() == ["/test_helper"]
    assert not change_state(ros.helper, "/excite", Transition.TRANSITION_ACTIVATE), "activated beside a commander"
    ros.helper.destroy_publisher(other)

    for bad, words in (({"amplitude_ma": 900.0}, "input_max"), ({"joint": "stick"}, "one of"),
                       ({"guard_band_fraction": 0.6}, "0.45")):
        res = set_parameters(ros.helper, "/excite", bad)
        assert not res[0].successful and words in res[0].reason, (bad, res[0].reason)


def test_the_one_process_identify_stack_commands_in_the_receive_thread(cfg):
    """bridge + simulated PLC + experiment in one process: the run starts once the bridge passes commands,
    moves the boom, each command carries its sample's stamp, and it ends done."""
    from excavator_control.ros.identify_stack import IdentifyStack

    ros = Ros(["--ros-args", "-p", "can_bridge:interface:=virtual", "-p", f"can_bridge:channel:={channel()}",
               "-p", "can_bridge:simulation.excitation_joint:=boom", "-p", "excite:duration_s:=1.5",
               "-p", "excite:amplitude_ma:=25.0", "-p", "excite:start_delay_s:=0.2"])
    try:
        cmd = ros.record(JointState, tp.VALVE_COMMAND)
        ref = ros.record(JointState, tp.REFERENCE)
        states = ros.record(JointState, tp.CYLINDER_STATES)
        st = IdentifyStack(sim=True, context=ros.context)
        for n in st.nodes:
            ros.add(n)
        st.start(True)
        assert ref.wait_count(100, 20.0), "the experiment did not run"
        assert cmd.wait_for(lambda items: st.excite.loop.state == "done", 10.0), st.excite.loop.state
        # 1.5 s at 100 Hz: one tick per sample; a loaded machine loses a few (more would trip the bridge)
        assert st.cycles > 150 and 135 <= st.excite.loop.counters["ok"] <= 151, st.excite.loop.counters
        r_stamps = {m.header_stamp_ns(mm) for _, mm in ref.snapshot()}
        c_stamps = {m.header_stamp_ns(mm) for _, mm in cmd.snapshot()}
        rows = [mm for _, mm in states.snapshot() if m.header_stamp_ns(mm) in r_stamps]
        assert r_stamps <= c_stamps and len(rows) > 0.9 * len(r_stamps), "stamped with the sample they came from"
        y = np.array([mm.position for mm in rows])
        spread = y.max(axis=0) - y.min(axis=0)
        assert spread[0] > 1e-3 and np.all(spread[1:] < 1e-3), f"stroke spread {spread * 1e3} mm"
        assert st.bridge.bridge.latch.fault is None, st.bridge.bridge.latch.fault
    finally:
        ros.close()
