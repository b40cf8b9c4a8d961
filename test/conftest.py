"""Shared fixtures: the installed configuration, loaded once."""
import can
import pytest

from excavator_control.params import load_config


@pytest.fixture(scope="session")
def cfg():
    return load_config()


@pytest.fixture(scope="module")
def ref(cfg):
    """The installed typical excavation, planned once per module."""
    from excavator_control.planning.planner import plan

    return plan(cfg)


def _vcan0_available() -> bool:
    try:
        can.Bus(interface="socketcan", channel="vcan0").shutdown()
        return True
    except Exception:  # no AF_CAN, no vcan0, no permission: all mean "not here"
        return False


VCAN0 = _vcan0_available()


@pytest.fixture(params=["virtual", "socketcan"])
def kind(request):
    """CAN tests run on python-can's virtual bus, and on SocketCAN vcan0 where it exists."""
    if request.param == "socketcan" and not VCAN0:
        pytest.skip("vcan0 not available")
    return request.param


def bridge_settings(cfg, **changes):
    """cfg's bridge settings with ``changes`` (``interface``/``channel``/``bitrate`` go to the bus)."""
    import dataclasses

    bus_keys = {k: changes.pop(k) for k in ("interface", "channel", "bitrate") if k in changes}
    return dataclasses.replace(cfg.bridge, bus=dataclasses.replace(cfg.bridge.bus, **bus_keys), **changes)


def make_bridge(cfg, *, protocol=None, **kw):
    """A CanBridge of ``cfg``; ``kw``: bridge settings changes, else CanBridge keywords (clock, bus_factory, ...)."""
    from excavator_control.can.bridge import CanBridge

    fields = {"interface", "channel", "bitrate", "command_timeout_s", "sensor_timeout_s", "reopen_backoff_min_s",
              "reopen_backoff_max_s", "log_file"}
    changes = {k: kw.pop(k) for k in list(kw) if k in fields}
    return CanBridge(bridge_settings(cfg, **changes), cfg.cylinders, protocol or cfg.protocol, **kw)


def make_plc(cfg, plant, bus, **kw):
    """A PlcSim of ``cfg`` (watchdog from cfg.simulation unless given)."""
    from excavator_control.can.plc import PlcSim

    kw.setdefault("watchdog_timeout_s", cfg.simulation.watchdog_timeout_s)
    kw.setdefault("protocol", cfg.protocol)
    return PlcSim(cfg.cylinders, plant, bus, **kw)


# The launch tests run the real ROS stack (bridge, simulated PLC, EKF, MPC) against the clock on a shared
# 2-core VM; they assert zero fail-safe stops and the nominal tracking bounds. The host deschedules the
# whole VM now and then (measured on an idle VM: a 61 ms gap with steal time on both vCPUs in 40 s); the
# bridge no longer takes its own absence for the PLC's silence, but a stall that falls inside a cycle
# still trips the sensor or command timeout there, as it would on the machine. Those tests, and only
# those, run up to 3 times; a rerun shows as "R" and in the summary, so a flake stays visible. The unit
# tests never rerun.
LAUNCH_RERUNS = 2


def pytest_collection_modifyitems(config, items):
    for item in items:
        if item.fspath.basename.startswith("test_launch_") and item.fspath.basename != "test_launch_plan.py":
            item.add_marker(pytest.mark.flaky(reruns=LAUNCH_RERUNS))
