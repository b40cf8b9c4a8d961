"""Topic names and types: one table shared by the ROS nodes, the simulator's bags and the report.

All values SI: strokes m, velocities m/s, pressures Pa, valve currents A.
"""
from __future__ import annotations


# name -> (ROS type, what it carries)
TOPICS: dict[str, tuple[str, str]] = {
    "/excavator/cylinder_states": (
        "sensor_msgs/msg/JointState",
        "measured cylinders from the PLC: position = stroke [m], effort = load pressure P_L [Pa]"),
    "/excavator/chamber_pressures": (
        "std_msgs/msg/Float64MultiArray",
        "six chamber pressures [Pa], layout labels boom_piston, boom_rod, arm_piston, ...; every"
        " can_bridge.chamber_pressures_every-th PLC cycle (observers only)"),
    "/excavator/state_estimate": (
        "sensor_msgs/msg/JointState",
        "EKF estimate: position = stroke [m], velocity [m/s], effort = load pressure [Pa]"),
    "/excavator/disturbance_estimate": (
        "sensor_msgs/msg/JointState",
        "EKF lumped disturbance load pressure per joint: effort [Pa] (when enabled); stamp = the measurement's"),
    "/excavator/valve_command": (
        "sensor_msgs/msg/JointState",
        "valve currents boom, arm, bucket: effort [A] (dead zone compensated, within ±1 A); stamp = the"
        " measurement it was computed from"),
    "/excavator/reference_trajectory": (
        "trajectory_msgs/msg/JointTrajectory",
        "whole cylinder reference: positions = strokes [m], velocities [m/s]; transient local"),
    "/excavator/reference": (
        "sensor_msgs/msg/JointState",
        "the reference the controller tracked this tick: position = stroke [m], velocity [m/s]"),
    "/excavator/tip_reference": (
        "geometry_msgs/msg/PointStamped",
        "bucket tip of /excavator/reference (the reference tracked this tick), base_link [m]; stamp = the"
        " measurement's"),
    "/excavator/tip_measured": (
        "geometry_msgs/msg/PointStamped",
        "bucket tip of the measured strokes (linkage + eq. (1)), base_link [m]; stamp = the measurement's"),
    "/excavator/controller_status": (
        "std_msgs/msg/Float64MultiArray",
        "per tick: solve_ms, kind (0 anmpc, 1 lmpc), reason (0 ok, else the fail-safe), latency_ms, path_s and"
        " rate (path-following), index, stamp_sec/stamp_nsec (the measurement), then per joint status (0 ok,"
        " 1 held, 2 zeroed) and model input u [A]"),
    "/excavator/safety": (
        "diagnostic_msgs/msg/DiagnosticStatus",
        "the bridge's safety gate, on change (latched): level 0 commands pass, 1 not enabled, 2 safety stop"
        " (message: the fault); re-enable with the /can_bridge/enable service"),
    "/excavator/sim/plc_valves": (
        "sensor_msgs/msg/JointState",
        "simulated PLC only: the valve currents it applied this scan, effort [A]; stamp = the scan"),
    "/diagnostics": ("diagnostic_msgs/msg/DiagnosticArray", "REP-107 diagnostics of every node"),
    # -- seeing the machine (view node, robot_state_publisher): what RViz and Foxglove draw ------------
    "/joint_states": (
        "sensor_msgs/msg/JointState",
        "measured joint positions through the linkage, the URDF's movable joints in its order: swing_joint 0,"
        " boom/arm/bucket_joint theta2..theta4 [rad], <joint>_cylinder_pivot [rad], <joint>_cylinder_stroke [m];"
        " stamp = the measurement's"),
    "/excavator/reference_joint_states": (
        "sensor_msgs/msg/JointState",
        "the same joints for /excavator/reference (the reference tracked this tick); stamp = the measurement's"),
    "/excavator/tip_path": (
        "nav_msgs/msg/Path",
        "planned bucket-tip path of the reference trajectory, base_link; orientation = the bucket angle, pose"
        " stamps = when the reference gets there; empty after a stop; transient local"),
    "/excavator/tip_trail": (
        "nav_msgs/msg/Path",
        "measured bucket-tip trail, base_link: a point per view trail_period_s of measurement time over the"
        " last trail_window_s, published when a point is added"),
    "/robot_description": ("std_msgs/msg/String", "the URDF (excavator-urdf of the params file); transient local"),
    "/tf": ("tf2_msgs/msg/TFMessage", "link poses of the movable joints from /joint_states, stamped as it"),
    "/tf_static": ("tf2_msgs/msg/TFMessage", "link poses of the fixed joints (bucket tip, rod pins); transient local"),
}

CYLINDER_STATES = "/excavator/cylinder_states"
CHAMBER_PRESSURES = "/excavator/chamber_pressures"
STATE_ESTIMATE = "/excavator/state_estimate"
DISTURBANCE_ESTIMATE = "/excavator/disturbance_estimate"
VALVE_COMMAND = "/excavator/valve_command"
REFERENCE_TRAJECTORY = "/excavator/reference_trajectory"
REFERENCE = "/excavator/reference"
TIP_REFERENCE = "/excavator/tip_reference"
TIP_MEASURED = "/excavator/tip_measured"
CONTROLLER_STATUS = "/excavator/controller_status"
DIAGNOSTICS = "/diagnostics"
SAFETY = "/excavator/safety"
PLC_VALVES = "/excavator/sim/plc_valves"
JOINT_STATES = "/joint_states"
REFERENCE_JOINT_STATES = "/excavator/reference_joint_states"
TIP_PATH = "/excavator/tip_path"
TIP_TRAIL = "/excavator/tip_trail"
ROBOT_DESCRIPTION = "/robot_description"
TF = "/tf"
TF_STATIC = "/tf_static"
# drawing the arm: the view node's and robot_state_publisher's (README_view)
VIEW_TOPICS = (JOINT_STATES, REFERENCE_JOINT_STATES, TIP_PATH, TIP_TRAIL, ROBOT_DESCRIPTION, TF, TF_STATIC)
# topics excavator-sim's bags do not carry (no bridge, no PLC, no view in the simulator's loop); the
# report does not read them either
NOT_IN_SIM_BAGS = (DIAGNOSTICS, SAFETY, PLC_VALVES) + VIEW_TOPICS
