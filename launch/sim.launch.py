"""The excavator stack against the simulated PLC: no machine, no CAN hardware needed.

    ros2 launch excavator_control sim.launch.py [controller:=anmpc|lmpc] [params_file:=...]
        [trajectory:=<waypoints.yaml>] [scenario:=<scenario.yaml>] [record:=true]
        [can_interface:=virtual|socketcan] [can_channel:=vcan0]

can_interface:=virtual (default): sil_bus runs the can_bridge lifecycle node and the simulated PLC
in one process over python-can's virtual bus (WSL, containers, CI). can_interface:=socketcan
can_channel:=vcan0: plc_sim and can_bridge as separate processes on a vcan device
(``sudo ip link add dev vcan0 type vcan && sudo ip link set up vcan0``).
Same nodes, arguments and lifecycle activation as excavator.launch.py, which this file reuses.
"""
import importlib.util
import os

_spec = importlib.util.spec_from_file_location(
    "excavator_control_excavator_launch", os.path.join(os.path.dirname(os.path.abspath(__file__)),
                                                       "excavator.launch.py"))
_machine = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(_machine)


def generate_launch_description():
    return _machine.generate_launch_description(sim=True)
