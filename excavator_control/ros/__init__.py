"""ros: the ROS 2 layer — the nodes around the core loops, their parameters, QoS, diagnostics, the one-process stack.

- nodes (``excavator_control.ros.nodes``): ``CanBridgeNode`` / ``SimBridgeNode`` (sil_bus), ``EstimatorNode``,
  ``ControllerNode``, ``PlannerNode``, ``PlcSimNode``; :class:`Stack` (``stack``, ``sim_stack``: one process)
- ROS-free, tested without rclpy: :mod:`~excavator_control.ros.declarations` (what a node declares, how a
  change is judged), :mod:`~excavator_control.ros.health` (rates, diagnostic levels),
  :mod:`~excavator_control.ros.launch_plan` (what a launch starts)
- with rclpy: :mod:`~excavator_control.ros.params`, :mod:`~excavator_control.ros.qos`,
  :mod:`~excavator_control.ros.commander` (a valve commander's topics), :mod:`~excavator_control.ros.diagnostics`,
  :mod:`~excavator_control.ros.runtime`, :mod:`~excavator_control.ros.testing`

Importing this package imports nothing: the ROS-free modules load without ROS installed.
"""
from excavator_control._api import lazy_api

__getattr__, __dir__, __all__ = lazy_api(__name__, {"Stack": "stack"})
