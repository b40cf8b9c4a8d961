"""The topics of a valve commander (the controller, or the identification experiment instead of it).

Both publish the same three: /excavator/valve_command (what goes to the valves), /excavator/reference
(what was tracked) and /excavator/controller_status (the bridge reads a fault from its ``reason``), as
lifecycle publishers: nothing goes out while the node is inactive.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from excavator_control.interfaces import topics as tp
from excavator_control.params.schema import JOINTS
from excavator_control.ros.qos import publisher_qos
from excavator_control.ros.wire import joint_state, status_array

ZERO_REPEATS = 3  # zero commands sent on deactivate/shutdown/exit (one may be lost on a lossy link)


class CommanderTopics:
    def __init__(self, node, status_extra: Sequence[str]):
        """``status_extra``: the status labels between ``reason`` and the per-joint pairs."""
        self.cmd = node.create_lifecycle_publisher(JointState, tp.VALVE_COMMAND, publisher_qos(tp.VALVE_COMMAND))
        self.ref = node.create_lifecycle_publisher(JointState, tp.REFERENCE, publisher_qos(tp.REFERENCE))
        self.status = node.create_lifecycle_publisher(Float64MultiArray, tp.CONTROLLER_STATUS,
                                                      publisher_qos(tp.CONTROLLER_STATUS))
        self._status = status_array(JOINTS, status_extra)

    @property
    def active(self) -> bool:
        return self.cmd.is_activated

    def command(self, stamp_ns: int, currents) -> None:
        self.cmd.publish(joint_state(stamp_ns, JOINTS, effort=currents))

    def reference(self, stamp_ns: int, strokes, velocities) -> None:
        self.ref.publish(joint_state(stamp_ns, JOINTS, strokes, velocities))

    def status_values(self, values: Sequence[float]) -> None:
        self.status.publish(self._status.msg(values))

    def zero(self, stamp_ns: int) -> None:
        for _ in range(ZERO_REPEATS):
            self.command(stamp_ns, np.zeros(len(JOINTS)))
