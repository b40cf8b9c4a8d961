"""``plc_sim``: the simulated PLC and machine (:class:`~excavator_control.can.plc.PlcSim` around the plant
of ``simulation.*``) on a CAN channel, in real time.

Default socketcan vcan0 (``sudo ip link add dev vcan0 type vcan && sudo ip link set up vcan0``). The
PLC scan runs every Ts on its own thread (:func:`~excavator_control.can.plc.run_realtime`) and reports
ticks, overruns, the watchdog, the mode and rejected command frames on /diagnostics. With
``simulation.start_at_trajectory`` the machine starts at the first sample of the trajectory, as
``excavator-sim`` does. Every scan publishes the valve currents it applied on /excavator/sim/plc_valves
(what the machine really got: the fail-safe tests watch it), stamped with the scan's time. Each scan
sends its frames at its deadline and steps the plant and publishes half a period later
(``WORK_AT``): in the one-process SIL stack the simulated PLC shares the PC's interpreter, and its
work then falls after the PC's cycle, not into it. Every parameter is read-only (restart to change).
"""
from __future__ import annotations

import threading
import time

from rclpy.node import Node
from sensor_msgs.msg import JointState

from excavator_control.can.protocol import MODES, WATCHDOG_STATES
from excavator_control.interfaces import topics as tp
from excavator_control.params.config import Config
from excavator_control.params.schema import JOINTS
from excavator_control.ros.diagnostics import Diagnostics
from excavator_control.ros.health import RateMeter
from excavator_control.ros.params import NodeParameters
from excavator_control.ros.qos import NoQosEventHandlers, publisher_qos
from excavator_control.ros.runtime import Clocks, StartupError, run_main, setup_or_destroy
from excavator_control.ros.wire import joint_state

NS = 1_000_000_000
WORK_AT = 0.5  # the plant's step and the topic, as a fraction of the scan period after the frames


class SimulatedPlc:
    """The simulated machine and its PLC on ``interface``/``channel``, scanning every Ts on a thread; adds
    its status to ``node``'s diagnostics."""

    def __init__(self, node, cfg: Config, interface: str, channel: str, bitrate: int = 500000):
        import can  # noqa: PLC0415 - python-can only where a bus is opened

        from excavator_control.can.plc import PlcSim  # noqa: PLC0415
        from excavator_control.sim.machine import simulated_plant  # noqa: PLC0415 - scipy

        self.node, self.cfg = node, cfg
        self.interface, self.channel = interface, channel
        try:
            self.plant = simulated_plant(cfg)
        except (ValueError, OSError) as e:
            raise StartupError(f"cannot build the simulated machine: {e}") from e
        try:
            self.bus = can.Bus(interface=interface, channel=channel, bitrate=bitrate)
        except (can.CanError, OSError, ValueError, ImportError) as e:
            raise StartupError(f"simulated PLC cannot open CAN {interface}/{channel}: {e}"
                               + (" (set it up: sudo ip link add dev vcan0 type vcan && sudo ip link set up"
                                  " vcan0)" if interface == "socketcan" else "")) from e
        self.sim = PlcSim(cfg.cylinders, self.plant, self.bus, watchdog_timeout_s=cfg.simulation.watchdog_timeout_s,
                          heartbeat_timeout_s=cfg.simulation.heartbeat_timeout_s,
                          ts=cfg.sample_time_s, protocol=cfg.protocol)
        self.clocks = Clocks(node)
        self.pub_valves = node.create_publisher(JointState, tp.PLC_VALVES, publisher_qos(tp.PLC_VALVES))
        self._stop = threading.Event()
        self.error = ""
        self.rate = RateMeter()
        self._thread = threading.Thread(target=self._run, name="plc_sim scan cycle", daemon=True)
        self._thread.start()
        node.diag.add("plc_sim", self.diagnostics)
        y = ", ".join(f"{j} {v * 1e3:.1f} mm" for j, v in zip(JOINTS, self.plant.state[:, 0]))
        node.get_logger().info(f"simulated PLC on {interface}/{channel} every {cfg.sample_time_s * 1e3:g} ms,"
                               f" watchdog {self.sim.watchdog_timeout * 1e3:g} ms; machine at {y}")

    def _run(self) -> None:
        from excavator_control.can.plc import run_realtime  # noqa: PLC0415

        try:
            run_realtime(self.sim, self.cfg.sample_time_s, stop=self._stop, on_tick=self._on_scan, work_at=WORK_AT)
        except Exception as e:  # the simulated machine stops; diagnostics say why
            self.error = f"{type(e).__name__}: {e}"
            self.node.get_logger().error(f"PLC simulation stopped: {self.error}")

    def _on_scan(self, out) -> None:
        self.rate.add(out.now)
        try:
            self.pub_valves.publish(joint_state(self.clocks.to_ros(int(out.now * NS)), JOINTS, effort=out.valves))
        except Exception:  # the context is shutting down: the scan goes on
            pass

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.bus.shutdown()

    def diagnostics(self):
        now = time.monotonic()
        s = self.sim
        last = s.last
        status = last.status if last is not None else {}
        values = {"interface": self.interface, "channel": self.channel, "scan_rate_hz": self.rate.rate(now),
                  **{f"stats.{k}": v for k, v in s.stats.items()},
                  **{f"rejected.{k}": v for k, v in s.rejected.items()},
                  "mode": MODES.get(int(status.get("mode", 0)), "?"),
                  "watchdog": WATCHDOG_STATES.get(s.wd_state, str(s.wd_state)),
                  **({f"valve_current_A.{j}": float(v) for j, v in zip(JOINTS, last.valves)} if last else {}),
                  **{f"stroke_m.{j}": float(v) for j, v in zip(JOINTS, self.plant.state[:, 0])}}
        if self.error or not self._thread.is_alive():
            return 2, f"PLC simulation stopped: {self.error or 'thread ended'}", values
        values["faults"] = ",".join(k for k, v in s.faults.items() if v)
        values.update({f"cause.{k}": v for k, v in s.causes.items()})
        if s.latched:
            return 1, f"latched {values['faults']}: valves zero until a Reset (the bridge's re-enable)", values
        return 0, f"scan cycle running, mode {values['mode']}", values


class PlcSimNode(NoQosEventHandlers, Node):
    def __init__(self, name: str = "plc_sim", **kwargs):
        super().__init__(name, **kwargs)
        setup_or_destroy(self, self._setup)

    def _setup(self) -> None:
        self.params = NodeParameters(self, "plc_sim")
        self.diag = Diagnostics(self)
        p = self.params
        self.plc = SimulatedPlc(self, p.config, p["interface"], p["channel"], p["bitrate"])

    def close(self) -> None:
        self.plc.close()


def main(args=None) -> int:
    return run_main(PlcSimNode, args, name="plc_sim")
