"""The excavator stack on the machine: can_bridge (socketcan can0), estimator, controller, planner.

    ros2 launch excavator_control excavator.launch.py [controller:=anmpc|lmpc] [params_file:=...]
        [trajectory:=<waypoints.yaml>] [can_interface:=socketcan] [can_channel:=can0] [record:=true]

Bring the CAN interface up first: ``sudo ip link set can0 up type can bitrate 500000``.
The lifecycle nodes (can_bridge, controller) are configured and activated by this file
(``activate:=false`` leaves them unconfigured, for ``ros2 lifecycle set``). ``record:=true`` runs
``ros2 bag record -s mcap`` of every topic of excavator_control.topics into
<bag_dir>/excavator_<YYYYmmdd_HHMMSS> (read it with ``excavator-report``).
sim.launch.py includes this file with ``sim:=true`` (the simulated PLC instead of the machine).
"""
from __future__ import annotations

import os
import tempfile
import time

import yaml
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, EmitEvent, ExecuteProcess, LogInfo, OpaqueFunction, RegisterEventHandler
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import LifecycleNode, Node
from launch_ros.event_handlers import OnStateTransition
from launch_ros.events.lifecycle import ChangeState
from lifecycle_msgs.msg import Transition

try:
    from launch.events import matches_action
except ImportError:  # older launch
    from launch.events.matchers import matches_action

PACKAGE = "excavator_control"


def _default_params_file() -> str:
    from excavator_control.config import default_config_path

    return str(default_config_path())


def arguments(sim: bool) -> list:
    """The launch arguments (sim.launch.py: the simulated defaults)."""
    return [
        DeclareLaunchArgument("controller", default_value="anmpc", choices=["anmpc", "lmpc"],
                              description="MPC variant at start (switch at runtime: ros2 param set /controller"
                                          " controller_type lmpc)"),
        DeclareLaunchArgument("params_file", default_value=_default_params_file(),
                              description="ROS params file: shared '/**' keys plus a section per node"),
        DeclareLaunchArgument("trajectory", default_value="",
                              description="waypoint file; empty: the installed typical excavation"),
        DeclareLaunchArgument("can_interface", default_value="virtual" if sim else "socketcan",
                              description="python-can interface" + (
                                  ": virtual = bridge + simulated PLC in one process (sil_bus);"
                                  " socketcan = plc_sim and can_bridge on can_channel" if sim else "")),
        DeclareLaunchArgument("can_channel", default_value="vcan0" if sim else "can0",
                              description="CAN channel (for virtual: any name)"),
        DeclareLaunchArgument("record", default_value="false", choices=["true", "false"],
                              description="record every excavator_control topic with ros2 bag (mcap)"),
        DeclareLaunchArgument("bag_dir", default_value="runs",
                              description="folder of the recorded bags (record:=true)"),
        DeclareLaunchArgument("activate", default_value="true", choices=["true", "false"],
                              description="configure and activate the lifecycle nodes"),
        DeclareLaunchArgument("scenario", default_value="",
                              description="simulated plant scenario (sim only); empty: nominal"),
        DeclareLaunchArgument("sim", default_value="true" if sim else "false", choices=["true", "false"],
                              description="simulated PLC instead of the machine"),
    ]


def _activate(node) -> list:
    """configure now, activate once the node reports 'inactive' (launch_ros lifecycle events)."""
    return [
        RegisterEventHandler(OnStateTransition(
            target_lifecycle_node=node, start_state="configuring", goal_state="inactive",
            entities=[EmitEvent(event=ChangeState(lifecycle_node_matcher=matches_action(node),
                                                  transition_id=Transition.TRANSITION_ACTIVATE))])),
        EmitEvent(event=ChangeState(lifecycle_node_matcher=matches_action(node),
                                    transition_id=Transition.TRANSITION_CONFIGURE)),
    ]


def _plc_params_file(trajectory: str, scenario: str) -> str:
    """A params file with the launch's plc_sim overrides (sil_bus hands its files to its PLC node)."""
    fd, path = tempfile.mkstemp(prefix="excavator_plc_sim_", suffix=".yaml")
    with os.fdopen(fd, "w") as f:
        yaml.safe_dump({"plc_sim": {"ros__parameters": {"trajectory_file": trajectory, "scenario_file": scenario}}}, f)
    return path


def record_command(bag_dir: str, controller: str, stamp: str | None = None) -> list[str]:
    from excavator_control.topics import TOPICS

    stamp = stamp or time.strftime("%Y%m%d_%H%M%S")
    out = os.path.join(bag_dir, f"excavator_{stamp}")
    return ["ros2", "bag", "record", "-s", "mcap", "-o", out,
            "--custom-data", f"excavator_control.controller={controller}", "--topics", *TOPICS]


def _stack(context, *args, **kwargs) -> list:
    get = lambda name: LaunchConfiguration(name).perform(context)  # noqa: E731
    params_file, controller, trajectory = get("params_file"), get("controller"), get("trajectory")
    iface, channel, sim = get("can_interface"), get("can_channel"), get("sim") == "true"
    activate, record, scenario = get("activate") == "true", get("record") == "true", get("scenario")
    if not os.path.isfile(params_file):
        raise RuntimeError(f"params_file {params_file!r} does not exist")
    bus = {"interface": iface, "channel": channel}
    actions: list = []

    in_process_plc = sim and iface == "virtual"
    bridge_params = [params_file, bus]
    if in_process_plc:
        bridge_params = [params_file, _plc_params_file(trajectory, scenario), bus]
    elif iface == "virtual":
        actions.append(LogInfo(msg="can_interface:=virtual without sim: nothing answers on the bus"
                                   " (use sim.launch.py for the in-process simulated PLC)"))
    bridge = LifecycleNode(package=PACKAGE, executable="sil_bus" if in_process_plc else "can_bridge",
                           name="can_bridge", namespace="", output="screen", parameters=bridge_params)
    if sim and not in_process_plc:
        actions.append(Node(package=PACKAGE, executable="plc_sim", name="plc_sim", namespace="", output="screen",
                            parameters=[params_file, {**bus, "trajectory_file": trajectory,
                                                      "scenario_file": scenario}]))
    ctrl = LifecycleNode(package=PACKAGE, executable="controller", name="controller", namespace="", output="screen",
                         parameters=[params_file, {"controller_type": controller}])
    actions += [
        bridge,
        Node(package=PACKAGE, executable="estimator", name="estimator", namespace="", output="screen",
             parameters=[params_file]),
        ctrl,
        Node(package=PACKAGE, executable="planner", name="planner", namespace="", output="screen",
             parameters=[params_file, {"trajectory_file": trajectory}]),
    ]
    if activate:
        actions += _activate(bridge) + _activate(ctrl)
    if record:
        cmd = record_command(get("bag_dir"), controller)
        actions += [LogInfo(msg=f"recording to {cmd[6]}"), ExecuteProcess(cmd=cmd, output="screen")]
    return actions


def generate_launch_description(sim: bool = False) -> LaunchDescription:
    return LaunchDescription(arguments(sim) + [OpaqueFunction(function=_stack)])
