"""The identification experiment in one process: ``can_bridge`` and ``excite``, the command path by direct calls.

``identify_stack`` (the machine) and ``sim_identify_stack`` (the simulated PLC and plant in the bridge's
process, python-can's virtual bus) run the two nodes with their topics, parameters and lifecycle; each
PLC sample goes to the experiment loop and its command frame out in the bridge's receive thread, in
the cycle it arrived, as :mod:`excavator_control.ros.stack` runs the controller: no DDS hop can make a
command miss the scan after its sample (the one-sample actuation delay the bag reader assumes,
``identification.data``) or trip the bridge's command timeout.

The experiment learns the bridge's state before each tick (not passing: zero; a safety stop ends the
run), and its data faults latch the bridge's safety stop, as the controller's do (``ControlLink``).
Options: ``--no-activate`` leaves the lifecycle nodes unconfigured. The process exits with the
experiment's code when ``excite.exit_when_done`` ends it.
"""
from __future__ import annotations

import gc
import sys
import time

from excavator_control.control.loop import LATCHING
from excavator_control.identification.excitation import controller_reason
from excavator_control.ros.nodes.can_bridge import CanBridgeNode, SimBridgeNode
from excavator_control.ros.nodes.excite import ExciteNode
from excavator_control.ros.runtime import run
from excavator_control.ros.stack import GC_EVERY, NS, _args, start_frozen


class IdentifyStack:
    """Builds the bridge and the experiment and wires the command path (module docstring)."""

    def __init__(self, sim: bool, **node_kwargs):
        self.bridge = (SimBridgeNode if sim else CanBridgeNode)(**node_kwargs)
        self.excite = ExciteNode(subscribe=False, **node_kwargs)
        self.bridge.sample_hooks.append(self.on_sample)
        self.cycles = 0

    @property
    def nodes(self) -> list:
        return [self.bridge, self.excite]

    def on_sample(self, sample, ros_stamp: int) -> None:
        """One PLC cycle in the bridge's receive thread: the bridge's state, the loop, the frame, the topics."""
        bridge = self.bridge.bridge if self.bridge.active else None
        if bridge is None:
            self.excite.inhibit("can_bridge not active")
        else:
            self.excite.inhibit(bridge.stop_reason(), fault=bridge.latch.fault is not None)
        strokes, load_pressures, _ = sample.arrays()
        out = self.excite.tick(strokes, load_pressures, int(sample.stamp * NS))
        if out is None:  # not commanding: the bridge keeps sending zero
            return
        if bridge is not None:
            if controller_reason(out.reason) in LATCHING:
                bridge.trip(f"excite:{out.reason}", self.excite.loop.last_error if self.excite.loop else "")
            try:
                bridge.command(out.currents, now=sample.stamp)
            except ValueError:  # refused: the bridge sends zero now (counted there)
                pass
            bridge.tick()
            self.bridge.cmd_rate.add(time.monotonic())
        self.excite.publish(out, ros_stamp)  # observers and bags, after the frame went out
        self.cycles += 1
        if self.cycles % GC_EVERY == 0:
            gc.collect(0)

    def start(self, activate: bool) -> None:
        """Configure, freeze, activate (:func:`~excavator_control.ros.stack.start_frozen`)."""
        start_frozen(self.nodes, self.nodes, activate)


def _main(sim: bool, args=None) -> int:
    opts = _args(sys.argv if args is None else args)
    holder: dict = {}

    def build():
        holder["stack"] = IdentifyStack(sim)
        return holder["stack"].nodes

    code = run(build, args, name="sim_identify_stack" if sim else "identify_stack",
               after_start=lambda nodes: holder["stack"].start(not opts.no_activate))
    code = code or (holder["stack"].excite.exit_code if "stack" in holder else 0)
    if code:
        raise SystemExit(code)
    return 0


def main(args=None) -> int:
    return _main(False, args)


def sim_main(args=None) -> int:
    return _main(True, args)
