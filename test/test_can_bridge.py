"""Bridge + simulated PLC: the data path over a real python-can bus (virtual, and socketcan/vcan0 where
present), and the PC's safety gate, each stop from its cause to the deliberate re-enable.

Time is a fake clock advanced by the tests. Over a real bus (:class:`Rig`) frames are awaited with
bus.recv(timeout) or the bridge's condition variable (get_sample / wait_rx), never with sleeps. The
safety rules run on :class:`Loop` as well: bridge and PLC joined by an in-memory wire, in the test's
thread (the PLC's frames go straight into ``on_message``), so every tick is exact.
"""
import collections
import queue
import threading
import types
import uuid

import can
import numpy as np
import pytest

from excavator_control.can.bridge import (CAN_ERR_BUSOFF, COMMAND_STREAK, PLC_ACTIVE_GRACE_S, RESET_FRAMES,
                                          RESET_GRACE_S, CanBridge)
from excavator_control.can.plc import MODE_ACTIVE, MODE_FAULT, MODE_INIT, MODE_STANDBY
from excavator_control.can.protocol import SENSOR_FRAMES, FrameRejected, crc8_j1850, e2e_crc
from excavator_control.can.safety import Plausibility, PlausibilityLimits
from excavator_control.model.hydraulics import load_pressure

from conftest import bridge_settings, make_bridge, make_plc

TS = 0.01
WAIT = 2.0  # s, upper bound for a frame to arrive; normally microseconds
BUDGET_S = 0.05  # any detected fault zeroes the valves within this (config/excavator.yaml, can_bridge)
COMMAND_ID = 0x200
CURRENTS = ("boom_current", "arm_current", "bucket_current")
MOVE = (0.5, -0.4, 0.3)  # beyond every dead zone (0.3, 0.22, 0.2 A): the strokes move
# Inside every dead zone: how the command stream starts after an enable, so that the frozen-stroke check
# does not trip on the first live frame after the rest (a library bug, see
# test_a_healthy_cylinder_starting_from_rest_is_not_frozen); the stub plant moves with any current.
CREEP = (0.1, 0.1, 0.1)


class FakeClock:
    def __init__(self, t=0.0):
        self.t = t

    def __call__(self):
        return self.t


class StubPlant:
    """Stand-in for plant.ExcavatorPlant: stroke integrates current (0.1 m/s per A), fixed pressures.
    ``stuck``: the stroke sensors keep reading what they read when it was set."""

    def __init__(self):
        self.strokes = np.array([0.1, 0.2, 0.3])
        self.p_piston = np.array([5.0e6, 6.0e6, 7.0e6])
        self.p_rod = np.array([1.0e6, 2.0e6, 3.0e6])
        self.currents = []
        self.stuck = None

    def step(self, valve_currents_A):
        assert valve_currents_A.shape == (3,)
        self.currents.append(valve_currents_A.copy())
        self.strokes = np.clip(self.strokes + 0.1 * valve_currents_A * TS, 0.0, 0.5)

    def measure(self):
        strokes = self.strokes if self.stuck is None else self.stuck
        return types.SimpleNamespace(strokes=strokes.copy(), p_piston=self.p_piston.copy(), p_rod=self.p_rod.copy())


def values_of(proto, msg):
    """A command frame's logical values."""
    return proto.decode(msg.arbitration_id, msg.data).values


def stopped(v):
    """A command frame that stops the machine: zero current and Enable 0."""
    return v is not None and v["enable"] == 0 and all(v[k] == 0.0 for k in CURRENTS)


def currents_of(v):
    return [v[k] for k in CURRENTS]


# -- over a real bus --------------------------------------------------------------------------------
class DroppingBus:
    """Wraps the PLC's bus; swallows the next ``drop[id]`` sends of a frame ID (a lost frame) and, while
    ``cut``, every command frame on its way in (the wire from the PC is broken)."""

    def __init__(self, bus):
        self.bus, self.drop, self.cut, self.delivered = bus, {}, False, 0

    def send(self, msg, timeout=None):
        if self.drop.get(msg.arbitration_id, 0) > 0:
            self.drop[msg.arbitration_id] -= 1
            return
        self.bus.send(msg, timeout)
        self.delivered += 1

    def recv(self, timeout=None):
        while True:
            msg = self.bus.recv(timeout)
            if msg is None or not (self.cut and msg.arbitration_id == COMMAND_ID):
                return msg
            timeout = 0.0


class Rig:
    """Bridge and PLC sim on one bus, plus a free bus for injecting and sniffing frames."""

    def __init__(self, cfg, kind, bridge=None, plc=None, plant=None):
        self.cfg, self.kind = cfg, kind
        # no trailing digits in a virtual channel name: the BLF writer would parse them as a channel number
        self.channel = "vcan0" if kind == "socketcan" else f"test-{uuid.uuid4().hex}-bus"
        self.clock = FakeClock()
        self.plant = plant or StubPlant()
        self.plc_bus = DroppingBus(self.bus())
        self.injector = self.bus()
        self.sniffer = None
        settings = bridge_settings(cfg, interface=kind, channel=self.channel, **(bridge or {}))
        self.bridge = CanBridge(settings, cfg.cylinders, cfg.protocol, clock=self.clock)
        self.plc = make_plc(cfg, self.plant, self.plc_bus, **(plc or {}))
        self.proto = self.bridge.protocol
        self._seen_tx = 0
        assert self.bridge.start(0.0)

    def bus(self):
        return can.Bus(interface=self.kind, channel=self.channel, receive_own_messages=False)

    def scan(self, dt=TS):
        """Advance the clock, run one PLC scan (waiting for a command frame the bridge has sent since the
        last one) and wait until the bridge has processed its frames; (PLC output, its sample or None)."""
        self.clock.t += dt
        tx = self.bridge.stats["tx_frames"]
        n, delivered = self.bridge.rx_count, self.plc_bus.delivered
        out = self.plc.tick(self.clock.t, rx_timeout=WAIT if tx > self._seen_tx else 0.0)
        self._seen_tx = tx
        assert self.bridge.wait_rx(n + self.plc_bus.delivered - delivered, WAIT), "sensor frames did not arrive"
        return out, self.bridge.get_sample(0.0)

    def cycle(self, dt=TS):
        """One PLC cycle and the bridge's sample of it."""
        out, sample = self.scan(dt)
        assert sample is not None, "no sample"
        return out, sample

    def step(self, currents=None, dt=TS):
        """A PLC scan, then (the controller's command and) the bridge's frame: (PLC output, sample, frame values)."""
        out, sample = self.scan(dt)
        if currents is not None:
            self.bridge.command(currents, self.clock.t)
        msg = self.bridge.tick(self.clock.t)
        return out, sample, values_of(self.proto, msg) if msg is not None else None

    def activate(self, currents=MOVE):
        """The deliberate enable, its Reset frames, then commands until the PLC drives the valves and the
        bridge's reset grace is over; the last step's PLC output."""
        done, why = self.bridge.enable(self.clock.t)
        assert done, why
        for _ in range(RESET_FRAMES):
            _, _, v = self.step()
            assert v["reset"] == 1 and v["enable"] == 0 and self.bridge.output == "resetting"
        t_reset = self.clock.t
        for _ in range(COMMAND_STREAK):  # the command stream starts: zero and Enable 0 until it runs
            out, _, v = self.step(CREEP)
            if self.bridge.output != "commands_not_steady":
                break
            assert stopped(v)
        assert v["enable"] == 1 and self.bridge.output == "active"
        for _ in range(2):  # the PLC applies the first command of ``currents`` in the second scan
            out, _, v = self.step(currents)
        while self.clock.t - t_reset <= RESET_GRACE_S:
            out, _, v = self.step(currents)
        assert out.status["mode"] == MODE_ACTIVE and out.valves == pytest.approx(currents, abs=1e-3)
        return out

    def sniff(self):
        """From now on, capture the bus's traffic (see :meth:`next_command`)."""
        self.sniffer = self.bus()

    def next_command(self):
        """The next command frame on the bus since :meth:`sniff`, waited for: (values)."""
        while True:
            m = self.sniffer.recv(WAIT)
            assert m is not None, "no command frame"
            if m.arbitration_id == COMMAND_ID:
                return values_of(self.proto, m)

    def inject(self, msg):
        n = self.bridge.rx_count
        self.injector.send(msg)
        assert self.bridge.wait_rx(n + 1, WAIT)

    def close(self):
        self.bridge.close()
        for b in (self.plc_bus.bus, self.injector, self.sniffer):
            if b is not None:
                b.shutdown()


@pytest.fixture
def rig(cfg, kind):
    r = Rig(cfg, kind)
    yield r
    r.close()


def clean(rejected, **expected):
    return {k: v for k, v in rejected.items() if v} == expected


# -- in the test's thread -------------------------------------------------------------------------------
Frame = collections.namedtuple("Frame", "t values output receiving")


class LibraryBug(Exception):
    """A known library bug met by a test (``xfail(raises=LibraryBug, strict=True)``)."""


class FakeBus(can.BusABC):
    """A bus whose send and/or recv fail on demand; received frames come from ``rx``; ``on_send`` sees
    every frame sent."""

    def __init__(self, send_error=None, recv_error=None, on_send=None):
        super().__init__(channel="fake")
        self.send_error, self.recv_error, self.on_send = send_error, recv_error, on_send
        self.sent, self.rx = [], queue.Queue()
        self.recv_failed = threading.Event()
        self.closed = False

    def send(self, msg, timeout=None):
        if self.send_error:
            raise self.send_error
        self.sent.append(msg)
        if self.on_send is not None:
            self.on_send(msg)

    def _recv_internal(self, timeout):
        return self.recv(timeout), False

    def recv(self, timeout=None):
        if self.recv_error:
            self.recv_failed.set()
            raise self.recv_error
        if self.closed:
            return None
        try:
            return self.rx.get(timeout=timeout)
        except queue.Empty:
            return None

    def shutdown(self):
        self.closed = True
        self.rx.put(None)  # the receive thread wakes now, not at its next poll
        super().shutdown()


class Loop:
    """Bridge and PLC on an in-memory wire, in the test's thread: the PLC's frames go straight into the
    bridge's ``on_message`` (a stop found there is sent from inside it), the bridge's frames queue for the
    PLC's next scan unless ``drop(values)`` says the wire loses them. ``frames``: every command frame
    the bridge sent, with the time, its ``output`` and whether it left from inside ``on_message``."""

    def __init__(self, cfg, bridge=None, plc=None, plant=None):
        self.clock = FakeClock()
        self.plant = plant or StubPlant()
        self.inbox = collections.deque()
        self.frames: list[Frame] = []
        self.drop = None
        self.receiving = False
        self.bridge = CanBridge(bridge_settings(cfg, **(bridge or {})), cfg.cylinders, cfg.protocol,
                                bus_factory=lambda: FakeBus(on_send=self._from_pc), clock=self.clock)
        self.plc = make_plc(cfg, self.plant, self, **(plc or {}))
        self.outputs = []  # every PLC scan's output
        assert self.bridge.start(0.0)

    # the PLC's end of the wire
    def send(self, msg, timeout=None):
        self.receiving = True
        try:
            self.bridge.on_message(msg)
        finally:
            self.receiving = False

    def recv(self, timeout=None):
        return self.inbox.popleft() if self.inbox else None

    def _from_pc(self, msg):
        v = values_of(self.bridge.protocol, msg)
        self.frames.append(Frame(self.clock.t, v, self.bridge.output, self.receiving))
        if self.drop is None or not self.drop(v):
            self.inbox.append(msg)

    def step(self, currents=None, scan=True):
        """One cycle at t + Ts: the PLC scans (reading what the bridge sent before) and its sample reaches
        the bridge; (the controller's command;) the bridge's frame. (PLC output, frame values or None)."""
        self.clock.t += TS
        out = None
        if scan:
            out = self.plc.tick(self.clock.t)
            self.outputs.append(out)
        if currents is not None:
            self.bridge.command(currents, self.clock.t)
        msg = self.bridge.tick(self.clock.t)
        return out, values_of(self.bridge.protocol, msg) if msg is not None else None

    def run(self, n, currents=MOVE):
        return [self.step(currents) for _ in range(n)]

    def activate(self, currents=MOVE):
        """As :meth:`Rig.activate`: enable, Reset frames, commands until the valves move, past the grace.
        The enable's message is kept in ``enabled``."""
        if self.bridge.latest() is None:
            self.step()  # the first sample
        done, self.enabled = self.bridge.enable(self.clock.t)
        assert done, self.enabled
        for _ in range(RESET_FRAMES):
            _, v = self.step()
            assert v["reset"] == 1 and v["enable"] == 0 and self.bridge.output == "resetting"
        t_reset = self.clock.t
        for _ in range(COMMAND_STREAK):  # the command stream starts: zero and Enable 0 until it runs
            _, v = self.step(CREEP)
            if self.bridge.output != "commands_not_steady":
                break
            assert stopped(v)
        assert v["enable"] == 1 and self.bridge.output == "active" and currents_of(v) == pytest.approx(CREEP)
        for _ in range(2):  # the PLC applies the first command of ``currents`` in the second scan
            out, v = self.step(currents)
        while self.clock.t - t_reset <= RESET_GRACE_S:
            out, v = self.step(currents)
        assert out.status["mode"] == MODE_ACTIVE and out.valves == pytest.approx(currents, abs=1e-3)
        assert self.bridge.latch.fault is None and self.bridge.stop_reason() is None
        return out

    def trip_frame(self):
        """The first frame sent after the latch tripped (the stop the PLC gets)."""
        since = self.bridge.latch.fault.since
        return next(f for f in self.frames if f.t >= since and f.output == "latched")

    def close(self):
        self.bridge.close()


@pytest.fixture
def make_loop(cfg):
    loops = []

    def make(**kw):
        loops.append(Loop(cfg, **kw))
        return loops[-1]

    yield make
    for loop in loops:
        loop.close()


@pytest.fixture
def loop(make_loop):
    return make_loop()


def assert_latched(loop, reason, steps=5, currents=MOVE):
    """The cause is gone, the controller commands again: zero + Enable 0 all the same, the PLC's valves at
    zero; only the deliberate re-enable (and the PLC's Reset) brings motion back."""
    for _ in range(steps):
        out, v = loop.step(currents)
        assert stopped(v) and loop.bridge.output == "latched" and np.all(out.valves == 0.0)
    assert loop.bridge.latch.fault.reason == reason and loop.bridge.stop_reason() == f"safety stop: {reason}"
    assert not loop.bridge.health()["ok"]
    loop.activate((0.2, 0.3, -0.25))
    assert loop.enabled.startswith(f"re-enabled (was: {reason}: ")
    assert loop.plant.currents[-1] == pytest.approx([0.2, 0.3, -0.25], abs=1e-3)


def sensor_frames(proto, counter, strokes=(0.1, 0.2, 0.3), **status):
    """The four frames of one PLC cycle: an Active PLC, all well, unless ``status`` says otherwise."""
    v = {"strokes": dict(zip(("boom_stroke", "arm_stroke", "bucket_stroke"), strokes)),
         "piston_pressures": {"boom_p_piston": 5e6, "arm_p_piston": 5e6, "bucket_p_piston": 5e6},
         "rod_pressures": {"boom_p_rod": 1e6, "arm_p_rod": 1e6, "bucket_p_rod": 1e6},
         "status": {"mode": 2, "fault_watchdog": 0, "fault_command": 0, "fault_sensor": 0, "fault_estop": 0,
                    "watchdog_state": 1, "valves_enabled": 1, "command_age": 0.0, **status}}
    return [proto.encode(k, v[k], counter) for k in SENSOR_FRAMES]


def bad_crc(msg):
    return can.Message(arbitration_id=msg.arbitration_id, is_extended_id=False,
                       data=bytes(msg.data[:7]) + bytes([msg.data[7] ^ 0xFF]))


# -- data path ----------------------------------------------------------------------------------
def test_100_cycles_give_100_coherent_samples_at_100hz(rig, cfg):
    ratio = np.array([cfg.cylinder(j).area_ratio for j in ("boom", "arm", "bucket")])
    for k in range(100):
        rig.plant.p_piston = np.array([5.0e6, 6.0e6, 7.0e6]) + 1.0e5 * k  # distinct values per cycle
        out, s = rig.cycle()
        assert s.seq == k + 1 and s.counter == k % 16 and s.stamp == rig.clock.t and s.lost == 0
        np.testing.assert_allclose(s.strokes, rig.plant.strokes, atol=0.5e-5)
        np.testing.assert_allclose(s.p_piston, rig.plant.p_piston, atol=500.0)
        np.testing.assert_allclose(s.p_rod, rig.plant.p_rod, atol=500.0)
        np.testing.assert_allclose(s.p_load, load_pressure(s.p_piston, s.p_rod, ratio))
        assert s.status.mode_name == "Init" and not s.status.fault_watchdog and s.status.watchdog_state == 0
        assert not s.strokes.flags.writeable
    assert rig.bridge.get_sample(0.0) is None  # exactly one sample per cycle
    d = rig.bridge.diagnostics()
    assert d["rate_hz.frame"] == pytest.approx(400.0) and d["rate_hz.sample"] == pytest.approx(100.0)
    assert d["age_s.sample"] == 0.0 and d["plc.mode"] == "Init" and d["counters.lost_cycles"] == 0
    assert clean(rig.bridge.rejected) and rig.bridge.stats["rx_frames"] == 400
    assert rig.bridge.latch.fault is None and rig.bridge.output == "disabled"  # never ticked, never enabled


def test_commands_reach_the_plant_within_1ma(rig):
    rig.cycle()
    rig.activate((0.3, -0.5, 0.9))
    out, s = rig.cycle()  # the PLC reads the last command
    np.testing.assert_allclose(rig.plant.currents[-1], [0.3, -0.5, 0.9], atol=1e-3)
    np.testing.assert_allclose(out.valves, [0.3, -0.5, 0.9], atol=1e-3)
    assert s.status.mode_name == "Active" and s.status.valves_enabled and s.status.command_age == 0.0
    assert rig.bridge.output == "active" and rig.bridge.health()["ok"]
    out, s, v = rig.step([2.0, -7.0, 0.25])  # beyond current_max = 1 A: clipped by the bridge
    assert s.status.command_age == pytest.approx(0.01)  # this scan had no new command: one late cycle is fine
    assert out.valves[0] == pytest.approx(0.3, abs=1e-3) and s.status.mode_name == "Active"
    assert currents_of(v) == [1.0, -1.0, 0.25] and rig.bridge.stats["command_clipped"] == 1
    rig.cycle()
    np.testing.assert_allclose(rig.plant.currents[-1], [1.0, -1.0, 0.25], atol=1e-3)


def test_heartbeat_toggles_on_new_commands_only(rig):
    rig.cycle()
    rig.activate()
    beats = []
    for new in (True, False, True, True):
        out, _, v = rig.step(MOVE if new else None)
        beats.append(v["heartbeat"])
        assert out.status["mode"] == MODE_ACTIVE  # one repeated frame is within the PLC's heartbeat check
    assert beats[1] == beats[0] != beats[2] != beats[3]


# -- validation, each rule on the bus ---------------------------------------------------------------
@pytest.mark.parametrize("lost", [1, 2, 4])
def test_a_cycle_missing_a_frame_is_dropped_whole_and_counted(rig, lost):
    """No sample is ever assembled from part of a cycle; up to max_counter_jump - 1 lost cycles are counted
    in the next sample's ``lost``; a larger gap re-synchronises."""
    rig.cycle()  # cycle 0
    rig.plc_bus.drop[0x100] = lost
    for _ in range(lost):  # cycles 1..lost lack their stroke frame
        assert rig.scan()[1] is None
    samples = [rig.cycle()[1] for _ in range(3)]
    assert [s.counter for s in samples] == [lost + 1, lost + 2, lost + 3]
    gap = lost + 1 <= rig.proto.max_counter_jump
    assert [s.lost for s in samples] == [lost if gap else 0, 0, 0]
    assert clean(rig.bridge.rejected, cycle_incomplete_cycle=lost, **({} if gap else {"cycle_resync": 1}))
    assert rig.bridge.diagnostics()["counters.lost_cycles"] == (lost if gap else 0)


def test_a_replayed_frame_is_stale(rig):
    rig.sniff()
    rig.cycle()
    frame = rig.sniffer.recv(WAIT)  # the PLC's stroke frame, captured off the bus
    assert frame.arbitration_id == 0x100
    rig.inject(frame)
    assert clean(rig.bridge.rejected, cycle_stale=1) and rig.bridge.get_sample(0.0) is None


def test_a_second_valid_frame_for_one_part_drops_the_whole_cycle(rig):
    """A bogus frame that passes CRC and range checks: its genuine twin arrives in the same cycle."""
    rig.cycle()
    bogus = rig.proto.encode("strokes", {"boom_stroke": 0.25, "arm_stroke": 0.2, "bucket_stroke": 0.3}, 1)
    rig.inject(bogus)
    assert rig.scan()[1] is None  # cycle 1: two different stroke frames
    _, s = rig.cycle()
    assert s.counter == 2 and s.lost == 1
    np.testing.assert_allclose(s.strokes, rig.plant.strokes, atol=0.5e-5)  # nothing of the bogus frame
    assert clean(rig.bridge.rejected, cycle_conflict=1, cycle_conflicted_cycle=1)


def test_bad_crc_is_rejected(rig):
    rig.cycle()
    good = rig.proto.encode("strokes", {"boom_stroke": 0.2, "arm_stroke": 0.2, "bucket_stroke": 0.2}, 1)
    rig.inject(bad_crc(good))
    flipped = bytearray(good.data)
    flipped[2] ^= 0x04  # one bit error in the payload
    rig.inject(can.Message(arbitration_id=0x100, is_extended_id=False, data=flipped))
    assert clean(rig.bridge.rejected, bad_crc=2)
    _, s = rig.cycle()  # nothing of it leaked into the stroke values
    np.testing.assert_allclose(s.strokes, rig.plant.strokes, atol=0.5e-5)


@pytest.mark.parametrize("crc_of", ["piston_pressures", "status", "command", "plain"])
def test_a_crc_valid_for_another_data_id_is_bad_crc(rig, crc_of):
    """The E2E data ID is in every CRC: a stroke frame with the CRC of another frame's ID (or a plain
    CRC-8 over the payload) is rejected; the same bytes with the strokes' own ID pass."""
    rig.cycle()
    good = rig.proto.encode("strokes", {"boom_stroke": 0.2, "arm_stroke": 0.2, "bucket_stroke": 0.2}, 1)
    body = bytes(good.data[:7])
    crc = crc8_j1850(body) if crc_of == "plain" else e2e_crc(rig.proto.frames[crc_of].data_id, body)
    assert good.data[7] == e2e_crc(rig.proto.frames["strokes"].data_id, body) != crc
    rig.inject(can.Message(arbitration_id=0x100, is_extended_id=False, data=body + bytes([crc])))
    assert clean(rig.bridge.rejected, bad_crc=1)
    rig.inject(good)
    assert clean(rig.bridge.rejected, bad_crc=1)


@pytest.mark.parametrize("dlc", [0, 7])
def test_wrong_dlc_is_rejected(rig, dlc):
    rig.cycle()
    good = rig.proto.encode("rod_pressures", {"boom_p_rod": 1e6, "arm_p_rod": 1e6, "bucket_p_rod": 1e6}, 1)
    rig.inject(can.Message(arbitration_id=good.arbitration_id, is_extended_id=False, data=good.data[:dlc]))
    assert clean(rig.bridge.rejected, bad_dlc=1)


def test_out_of_range_value_is_rejected(rig):
    rig.cycle()  # counters at 0: the injected frame is the next cycle's (1)
    msg = rig.proto.encode("strokes", {"boom_stroke": 0.65, "arm_stroke": 0.2, "bucket_stroke": 0.2}, 1,
                           strict=False)  # 0.65 m fits 16 bits but is beyond the DBC's 0.6 m
    rig.inject(msg)
    assert clean(rig.bridge.rejected, out_of_range=1)
    assert rig.bridge.latest().strokes[0] == pytest.approx(0.1, abs=1e-5)
    _, s = rig.cycle()
    assert s.counter == 1 and s.strokes[0] == pytest.approx(0.1, abs=1e-5)


def test_unknown_ids_are_ignored_and_counted(rig):
    rig.cycle()
    for fid in (0x7FF, 0x200):  # a foreign frame; our own command ID (the bridge only receives sensors)
        rig.inject(can.Message(arbitration_id=fid, is_extended_id=False, data=bytes(8)))
    rig.inject(can.Message(arbitration_id=0x100, is_extended_id=True, data=bytes(8)))  # right ID, wrong format
    assert clean(rig.bridge.rejected, unknown_id=3)
    _, s = rig.cycle()
    assert s.seq == 2 and s.counter == 1


def test_rejected_frames_never_reach_a_sample_or_raise(cfg):
    b = make_bridge(cfg)
    for data in (b"", bytes(8), bytes(range(8))):
        b.on_message(can.Message(arbitration_id=0x100, is_extended_id=False, data=data))
    assert b.latest() is None and sum(b.rejected.values()) == 3
    with pytest.raises(FrameRejected):
        b.protocol.decode(0x100, bytes(8))


# -- the deliberate enable --------------------------------------------------------------------------
def test_nothing_moves_before_the_enable_and_only_commands_given_after_it(loop):
    for _ in range(3):
        out, v = loop.step(MOVE)  # the controller commands; the bridge is not enabled
        assert stopped(v) and v["reset"] == 0 and loop.bridge.output == "disabled"
    assert out.status["mode"] == MODE_STANDBY and np.all(out.valves == 0.0)
    assert loop.bridge.stop_reason() == "not enabled" and loop.bridge.latch.fault is None
    assert loop.bridge.causes(loop.clock.t) == []
    assert loop.bridge.enable(loop.clock.t) == (True, "enabled")
    for _ in range(3):  # RESET_FRAMES
        out, v = loop.step()
        assert (v["enable"], v["reset"]) == (0, 1) and currents_of(v) == [0.0] * 3
        assert loop.bridge.output == "resetting"
    out, v = loop.step()  # the command from before the enable is forgotten
    assert stopped(v) and v["reset"] == 0 and loop.bridge.output == "no_command"
    assert loop.bridge.stop_reason() is None and np.all(out.valves == 0.0)
    for _ in range(COMMAND_STREAK - 1):  # the command stream starts up: still zero, Enable 0
        out, v = loop.step(CREEP)
        assert stopped(v) and loop.bridge.output == "commands_not_steady" and np.all(out.valves == 0.0)
    out, v = loop.step(CREEP)  # it runs
    assert v["enable"] == 1 and currents_of(v) == pytest.approx(CREEP) and loop.bridge.output == "active"
    out, v = loop.step(MOVE)
    assert out.valves == pytest.approx(CREEP, abs=1e-3) and out.status["mode"] == MODE_ACTIVE
    out, v = loop.step(MOVE)
    assert out.valves == pytest.approx(MOVE, abs=1e-3)
    assert loop.plc.stats["resets"] == 0  # nothing was latched at the PLC
    assert loop.bridge.last_sent_at == loop.clock.t and loop.bridge.health()["enabled"]


def test_enable_is_refused_while_a_cause_is_present(cfg, make_loop):
    b = make_bridge(cfg, bus_factory=factory_of(OSError("No such device")))
    done, why = b.enable(0.0)  # never started: no bus, no data
    assert not done and "CAN bus down" in why and "no fresh plausible sensor data" in why
    assert not b.enabled and b.stop_reason() == "not enabled"
    b.close()

    loop = make_loop()
    assert loop.bridge.causes(0.0) == ["no fresh plausible sensor data from the PLC"]
    assert not loop.bridge.enable(0.0)[0]
    loop.step()
    t = loop.clock.t
    assert loop.bridge.causes(t) == []
    assert not loop.bridge.enable(t + cfg.bridge.sensor_timeout_s + 1e-3)[0]  # that sample is too old by then
    loop.plant.p_piston = np.array([5.0e7, 6.0e6, 7.0e6])  # a pressure gauge beyond its range
    loop.step()
    assert loop.bridge.causes(loop.clock.t) == ["the PLC reports a sensor fault"]
    done, why = loop.bridge.enable(loop.clock.t)
    assert not done and why == "not re-enabled: the PLC reports a sensor fault" and not loop.bridge.enabled
    assert loop.bridge.latch.fault.reason == "plc_fault:sensor"  # a PLC fault latches even while disabled
    loop.plant.p_piston = np.array([5.0e6, 6.0e6, 7.0e6])
    out, v = loop.step()
    assert stopped(v) and loop.bridge.output == "latched"
    done, why = loop.bridge.enable(loop.clock.t)
    assert done and why.startswith("re-enabled (was: plc_fault:sensor")


def test_an_armed_enable_completes_at_the_first_tick_without_a_cause(make_loop):
    loop = make_loop()
    done, why = loop.bridge.enable(0.0, wait_s=0.1)
    assert not done and why.startswith("armed") and "no fresh plausible sensor data" in why
    for _ in range(3):  # the PLC is not up yet
        out, v = loop.step(scan=False)
        assert stopped(v) and v["reset"] == 0 and loop.bridge.output == "disabled"
    out, v = loop.step()  # its first sample: the enable completes in this tick
    assert loop.bridge.enabled and (v["enable"], v["reset"]) == (0, 1) and loop.bridge.output == "resetting"

    late = make_loop()
    assert not late.bridge.enable(0.0, wait_s=0.03)[0]
    for _ in range(4):  # 40 ms without data: the armed enable expires
        late.step(scan=False)
    for _ in range(3):
        out, v = late.step()
        assert stopped(v) and v["reset"] == 0 and late.bridge.output == "disabled" and not late.bridge.enabled


def test_disable_is_a_deliberate_stop_not_a_fault(loop):
    loop.activate()
    loop.bridge.disable()
    for _ in range(5):
        out, v = loop.step(MOVE)
        assert stopped(v) and loop.bridge.output == "disabled" and loop.bridge.stop_reason() == "not enabled"
    assert np.all(out.valves == 0.0) and out.status["mode"] == MODE_STANDBY  # at the PLC: no fault either
    assert loop.bridge.latch.fault is None and not loop.plc.latched
    loop.activate()
    assert loop.enabled == "enabled"  # nothing to clear


# -- safety stops: each from its cause to the deliberate re-enable -------------------------------------
@pytest.mark.parametrize("timeout", [None, 0.025])  # configured; off the 10 ms grid: the tick is exact
def test_command_timeout_latches_zero_within_the_budget(make_loop, cfg, timeout):
    timeout = timeout or cfg.bridge.command_timeout_s
    # the PLC's heartbeat check would stop the valves as well
    loop = make_loop(bridge={"command_timeout_s": timeout}, plc={"heartbeat_timeout_s": 0.05})
    loop.activate()
    t_cmd = loop.clock.t  # the controller's last command; from here on the keep-alive timer ticks alone
    while loop.bridge.output == "active":
        out, v = loop.step()
        assert loop.clock.t - t_cmd < BUDGET_S
    trip, before = loop.frames[-1], loop.frames[-2]
    assert before.output == "active" and before.t - t_cmd <= timeout < trip.t - t_cmd  # the first tick past it
    assert stopped(trip.values) and loop.bridge.latch.fault.reason == "command_timeout"
    assert loop.bridge.latch.fault.since == trip.t
    out, v = loop.step()
    assert np.all(out.valves == 0.0) and loop.bridge.diagnostics()["faults.command_timeout"] == 1
    assert not loop.plc.latched
    assert_latched(loop, "command_timeout")


@pytest.mark.parametrize("timeout", [None, 0.025])
def test_sensor_timeout_latches_zero_within_the_budget(make_loop, cfg, timeout):
    timeout = timeout or cfg.bridge.sensor_timeout_s
    loop = make_loop(bridge={"sensor_timeout_s": timeout})
    loop.activate()
    t_sample = loop.bridge.latest().stamp
    while loop.bridge.output == "active":
        loop.step(MOVE, scan=False)  # the PLC went quiet; the controller predicts on
        assert loop.clock.t - t_sample < BUDGET_S
    trip, before = loop.frames[-1], loop.frames[-2]
    assert before.output == "active" and before.t - t_sample <= timeout < trip.t - t_sample
    assert stopped(trip.values) and loop.bridge.latch.fault.reason == "sensor_timeout"
    assert_latched(loop, "sensor_timeout")  # the PLC is back: fresh data alone does not resume


@pytest.mark.parametrize("fault", ["stroke_range:boom", "stroke_jump:arm", "stroke_frozen:boom"])
def test_an_implausible_sample_stops_at_once_and_reaches_no_consumer(loop, cfg, fault):
    currents = (0.5, 0.0, 0.0) if fault.startswith("stroke_frozen") else MOVE
    loop.activate(currents)
    seq = loop.bridge.latest().seq
    t0 = loop.clock.t
    if fault == "stroke_range:boom":
        loop.plant.strokes[0] = 0.45  # beyond stroke_max 0.38 m + 5 mm, inside the DBC's 0.6 m
    elif fault == "stroke_jump:arm":
        loop.plant.strokes[1] += 0.05  # 50 mm in one scan
    else:
        loop.plant.stuck = loop.plant.strokes.copy()  # from the next scan on the sensor reads this
    limit = max(BUDGET_S, PlausibilityLimits().frozen_time_s) + 2 * TS  # frozen: held frozen_time_s at least
    while loop.bridge.latch.fault is None:
        loop.step(currents)
        assert loop.clock.t - t0 <= limit
    trip = loop.bridge.latch.fault
    assert trip.reason == fault
    if fault.startswith("stroke_frozen"):  # unchanged since the scan after t0, while driven
        held = PlausibilityLimits().frozen_time_s
        assert held <= trip.since - (t0 + TS) + 1e-9 <= held + TS
    else:
        assert trip.since == loop.outputs[-1].now and trip.since - t0 <= TS + 1e-9  # the first sample with it
    frame = loop.trip_frame()
    assert frame.receiving and frame.t == trip.since and stopped(frame.values)  # from inside on_message
    assert loop.bridge.plausibility.counts[fault.split(":")[0]] >= 1
    samples = []
    while (s := loop.bridge.get_sample(0.0)) is not None:
        samples.append(s)
    assert samples[-1].seq >= seq and all(s.stamp < trip.since for s in samples)  # none of the implausible one
    out, v = loop.step(currents)
    assert np.all(out.valves == 0.0)  # the PLC's next scan
    if fault == "stroke_range:boom":
        loop.plant.strokes[0] = 0.1
    loop.plant.stuck = None
    assert_latched(loop, fault)


def test_a_stuck_sensor_of_a_valve_in_its_dead_zone_is_not_frozen(loop):
    loop.activate((0.25, 0.0, 0.0))  # boom: inside its 0.3 A dead zone, the cylinder does not move
    loop.plant.stuck = loop.plant.strokes.copy()
    loop.run(20, (0.25, 0.0, 0.0))
    assert loop.bridge.latch.fault is None and loop.bridge.output == "active"
    t0 = loop.clock.t
    while loop.bridge.latch.fault is None:  # driven beyond it: the same sensor is now frozen
        loop.step((0.6, 0.0, 0.0))  # held frozen_time_s from the scan the PLC first drives it
        assert loop.clock.t - t0 <= PlausibilityLimits().frozen_time_s + 2 * TS + 1e-9
    assert loop.bridge.latch.fault.reason == "stroke_frozen:boom"


def test_a_healthy_cylinder_starting_from_rest_is_not_frozen(loop):
    loop.activate(CREEP)
    loop.run(10, (0.0, 0.0, 0.0))  # at rest for 100 ms
    assert loop.bridge.latch.fault is None and np.all(loop.outputs[-1].valves == 0.0)
    loop.run(5, (0.6, 0.0, 0.0))  # the healthy sensor follows the cylinder as soon as the PLC drives it
    fault = loop.bridge.latch.fault
    if fault is not None:
        raise LibraryBug(f"{fault.reason}: {fault.detail}")


def test_plausibility_checks_what_the_wire_cannot_carry(cfg):
    """NaN strokes and pressures beyond physical bounds cannot pass the DBC's range check; the check
    itself still names them."""
    p = Plausibility(cfg.cylinders)
    strokes, pp, pr = (0.1, 0.2, 0.3), (5e6, 5e6, 5e6), (1e6, 1e6, 1e6)
    assert p.check(0.0, strokes, pp, pr) is None
    assert p.check(0.01, (0.1, float("nan"), 0.3), pp, pr)[0] == "stroke_nan:arm"
    assert p.check(0.02, strokes, (5e6, 5e6, 4.1e7), pr)[0] == "pressure_range:bucket_piston"
    assert p.check(0.03, strokes, pp, (-2e6, 1e6, 1e6))[0] == "pressure_range:boom_rod"
    assert p.check(0.04, strokes, pp, (1e6, float("inf"), 1e6))[0] == "pressure_range:arm_rod"
    assert p.check(0.05, (0.1, 0.2, 0.4), pp, pr)[0] == "stroke_range:bucket"
    assert dict(p.counts) == {"stroke_nan": 1, "pressure_range": 3, "stroke_range": 1}


@pytest.mark.parametrize("status, reason", [
    ({"fault_watchdog": 1, "watchdog_state": 2, "mode": 3}, "plc_fault:watchdog"),
    ({"fault_command": 1, "mode": 3}, "plc_fault:command"),
    ({"fault_sensor": 1}, "plc_fault:sensor"),
    ({"fault_estop": 1, "mode": 3}, "plc_fault:estop"),
    ({"fault_watchdog": 1, "fault_estop": 1, "mode": 3}, "plc_fault:estop"),  # the E-stop is named first
    ({"mode": 3}, "plc_fault:mode"),
])
def test_every_plc_fault_report_latches_by_name_from_inside_on_message(cfg, status, reason):
    clock, bus = FakeClock(), FakeBus()
    b = make_bridge(cfg, bus_factory=lambda: bus, clock=clock)
    try:
        assert b.start(0.0)
        k = run_active(b, clock)
        n = len(bus.sent)
        feed(b, clock, k, **status)
        assert len(bus.sent) == n + 1  # the zero left while the frame was received, before any tick
        assert stopped(values_of(b.protocol, bus.sent[-1]))
        assert b.latch.fault.reason == reason and b.latch.fault.since == clock.t and b.output == "latched"
        assert b.diagnostics()["faults.plc_fault"] == 1
        for k in range(k + 1, k + 4):  # the PLC reports all well again, the controller commands
            feed(b, clock, k)
            b.command((0.1, 0.1, 0.1))
            assert stopped(values_of(b.protocol, b.tick())) and b.output == "latched"
        run_active(b, clock, k + 1)
        assert b.output == "active" and b.latch.fault is None
    finally:
        b.close()


def test_the_plc_estop_stops_at_once_and_needs_release_enable_and_reset(loop):
    loop.activate()
    loop.plc.estop = True
    out, v = loop.step(MOVE)
    assert np.all(out.valves == 0.0) and out.status["fault_estop"] == 1  # the PLC's own stop, this scan
    frame = loop.trip_frame()
    assert loop.bridge.latch.fault.reason == "plc_fault:estop" and frame.receiving and stopped(frame.values)
    assert frame.t == loop.clock.t and stopped(v)
    done, why = loop.bridge.enable(loop.clock.t)
    assert not done and "E-stop pressed" in why
    loop.run(3)
    loop.plc.estop = False
    out, v = loop.step(MOVE)  # released: the PLC holds its Fault, the PC its stop; no cause left at the PC
    assert out.status["mode"] == MODE_FAULT and out.status["fault_estop"] == 0 and stopped(v)
    assert loop.bridge.causes(loop.clock.t) == []
    assert_latched(loop, "plc_fault:estop")
    assert loop.plc.stats["resets"] == 1  # the bridge's Reset frames cleared the PLC's latch


def test_a_plc_sensor_fault_stops_and_blocks_the_enable_until_it_clears(loop):
    loop.activate()
    loop.plant.p_piston = np.array([5.0e7, 6.0e6, 7.0e6])  # a gauge beyond 40 MPa: clipped and flagged
    out, v = loop.step(MOVE)
    assert out.status["fault_sensor"] == 1 and loop.bridge.latch.fault.reason == "plc_fault:sensor"
    frame = loop.trip_frame()
    assert frame.receiving and frame.t == loop.clock.t and stopped(frame.values)
    out, v = loop.step(MOVE)
    assert np.all(out.valves == 0.0)  # the PLC only reports it: the bridge's zero is what stops the valves
    assert "the PLC reports a sensor fault" in loop.bridge.enable(loop.clock.t)[1]
    loop.plant.p_piston = np.array([5.0e6, 6.0e6, 7.0e6])
    assert_latched(loop, "plc_fault:sensor")


def test_a_bridge_repeating_its_frame_is_stopped_by_the_plc_heartbeat(make_loop):
    loop = make_loop(bridge={"command_timeout_s": 0.1})  # the PC's own command timeout out of the way
    loop.activate()
    beat = loop.frames[-1].values["heartbeat"]  # the last new command
    scans = loop.plc.heartbeat_scans  # round(heartbeat_timeout_s / Ts)
    assert scans * TS <= 0.03 + 1e-9  # no command drives the valves for more than 30 ms (PlcSim)
    for k in range(1, scans + 2):
        out, v = loop.step()  # the keep-alive repeats the frame: new counter, same heartbeat
        if k <= scans:
            assert v["heartbeat"] == beat and v["enable"] == 1 and out.valves == pytest.approx(MOVE, abs=1e-3)
    # the PLC read the last new command one scan after it was sent; ``scans`` scans later without a new one: zero
    assert np.all(out.valves == 0.0) and out.status["fault_command"] == 1 and out.status["mode"] == MODE_FAULT
    assert loop.bridge.latch.fault.reason == "plc_fault:command" and loop.trip_frame().receiving
    assert_latched(loop, "plc_fault:command")


@pytest.mark.parametrize("in_flight", [False, True])
def test_a_plc_restart_stops_and_the_valves_wait_for_a_rising_edge(loop, in_flight):
    """A reboot that lost the PLC's queue reports Init: plc_restart. One that reads the bridge's Enable 1
    frame from before the restart goes to Standby without driving the valves (no rising edge):
    plc_inactive, as the bridge has been commanding for longer than the PLC may take."""
    loop.activate()
    loop.run(3)
    loop.plc.restart()
    if not in_flight:
        loop.inbox.clear()
    n = len(loop.plant.currents)
    out, v = loop.step(MOVE)
    assert out.status["mode"] == (MODE_STANDBY if in_flight else MODE_INIT) and np.all(out.valves == 0.0)
    assert loop.bridge.latch.fault.reason == ("plc_inactive" if in_flight else "plc_restart")
    frame = loop.trip_frame()
    assert frame.receiving and frame.t == loop.clock.t and stopped(frame.values) and stopped(v)
    out, v = loop.step(MOVE)
    assert out.status["mode"] == MODE_STANDBY and np.all(np.array(loop.plant.currents[n:]) == 0.0)
    assert_latched(loop, "plc_inactive" if in_flight else "plc_restart")


def test_a_plc_that_does_not_drive_the_valves_while_the_bridge_commands_is_a_stop(loop):
    """The wire loses every frame with Enable 0: the PLC never sees a rising edge and stays in Standby."""
    currents = (0.25, 0.2, 0.15)  # inside the dead zones: the frozen check stays out of it
    loop.drop = lambda v: v["enable"] == 0
    loop.step()
    assert loop.bridge.enable(loop.clock.t)[0]
    for _ in range(RESET_FRAMES):
        loop.step()
    t_reset = loop.frames[-1].t
    loop.run(COMMAND_STREAK, currents)
    t_active = loop.frames[-1].t
    assert loop.bridge.output == "active" and loop.frames[-2].output == "commands_not_steady"
    while loop.bridge.latch.fault is None:
        out, v = loop.step(currents)
        assert np.all(out.valves == 0.0) and out.status["mode"] == MODE_STANDBY
    trip = loop.bridge.latch.fault
    assert trip.reason == "plc_inactive"
    expected = next(o.now for o in loop.outputs if o.now > t_active and o.now - t_active > PLC_ACTIVE_GRACE_S
                    and o.now - t_reset >= RESET_GRACE_S)  # the first sample past both graces
    assert trip.since == expected and expected - t_active <= BUDGET_S
    frame = loop.trip_frame()
    assert frame.receiving and stopped(frame.values)
    loop.drop = None
    assert_latched(loop, "plc_inactive")


def test_a_sick_link_stops_the_machine(make_loop):
    """More than error_max_frames bad sensor frames (CRC, DLC, range) within error_window_s."""
    loop = make_loop(bridge={"error_max_frames": 2, "error_window_s": 0.1})
    loop.activate()
    proto = loop.bridge.protocol
    good = proto.encode("strokes", {"boom_stroke": 0.2, "arm_stroke": 0.2, "bucket_stroke": 0.2}, 9)
    bad = {"crc": bad_crc(good), "dlc": can.Message(arbitration_id=0x100, is_extended_id=False, data=good.data[:5]),
           "range": proto.encode("strokes", {"boom_stroke": 0.65, "arm_stroke": 0.2, "bucket_stroke": 0.2}, 9,
                                 strict=False)}
    t0 = loop.clock.t
    for k, kind in ((0, "crc"), (5, "dlc"), (6, None), (12, "range"), (13, "crc")):
        while loop.clock.t < t0 + k * TS - 1e-9:
            loop.step(MOVE)
        if kind is None:  # foreign traffic is not a sick link
            for _ in range(5):
                loop.send(can.Message(arbitration_id=0x7FF, is_extended_id=False, data=bytes(8)))
        else:
            loop.send(bad[kind])
        assert (loop.bridge.latch.fault is None) == (k < 13), k  # at 12: the first has left the 0.1 s window
    trip = loop.bridge.latch.fault
    assert trip.reason == "link_errors" and trip.since == loop.clock.t
    frame = loop.trip_frame()
    assert frame.receiving and frame.t == trip.since and stopped(frame.values)
    assert clean(loop.bridge.rejected, bad_crc=2, bad_dlc=1, out_of_range=1, unknown_id=5)
    assert_latched(loop, "link_errors")
    for _ in range(2):  # at the limit again ...
        loop.send(bad["crc"])
    loop.bridge.disable()
    assert loop.bridge.enable(loop.clock.t)[0]  # ... but a deliberate enable forgets the window
    loop.send(bad["crc"])
    assert loop.bridge.latch.fault is None


def test_a_stop_found_by_the_receive_thread_is_sent_from_it(rig):
    rig.cycle()
    rig.activate()
    rig.sniff()
    good = rig.proto.encode("strokes", {"boom_stroke": 0.2, "arm_stroke": 0.2, "bucket_stroke": 0.2}, 3)
    for _ in range(rig.cfg.bridge.error_max_frames):  # the limit, not beyond it
        rig.inject(bad_crc(good))
    assert rig.bridge.latch.fault is None
    rig.inject(bad_crc(good))  # one more within error_window_s: a sick link
    assert rig.bridge.latch.fault.reason == "link_errors" and rig.bridge.latch.fault.since == rig.clock.t
    assert stopped(rig.next_command())  # no tick by the test: the receive thread sent it
    assert clean(rig.bridge.rejected, bad_crc=rig.cfg.bridge.error_max_frames + 1)
    for _ in range(3):  # the cause is gone; the controller commands on
        out, _, v = rig.step(MOVE)
        assert np.all(out.valves == 0.0) and stopped(v) and rig.bridge.output == "latched"
    rig.activate((0.2, 0.2, 0.2))


def test_plc_watchdog_and_heartbeat_zero_the_valves_when_the_wire_from_the_pc_breaks(rig):
    rig.cycle()
    rig.activate((0.4, 0.4, 0.4))
    rig.plc_bus.cut = True  # nothing from the PC reaches the PLC; the bridge commands on
    heartbeat, watchdog = rig.plc.heartbeat_scans, rig.plc.watchdog_scans  # 3 and 4 scans as configured
    assert heartbeat < watchdog
    outs = [rig.step((0.4, 0.4, 0.4)) for _ in range(watchdog)]
    for k, (out, s, v) in enumerate(outs, 1):
        assert s.status.fault_command == (k >= heartbeat) and s.status.fault_watchdog == (k >= watchdog), k
        assert out.valves[0] == (pytest.approx(0.4) if k < heartbeat else 0.0), k  # late cycles are tolerated
    s = outs[heartbeat - 1][1]
    assert outs[-1][1].status.watchdog_state == 2
    assert rig.bridge.latch.fault.reason == "plc_fault:command" and rig.bridge.latch.fault.since == s.stamp
    assert all(stopped(v) for _, _, v in outs[heartbeat - 1:])
    rig.plc_bus.cut = False
    for _ in range(3):
        out, s, v = rig.step((0.4, 0.4, 0.4))
        assert np.all(out.valves == 0.0) and s.status.mode_name == "Fault" and stopped(v)
    rig.activate((0.4, 0.4, 0.4))
    assert rig.plc.stats["resets"] == 1 and not rig.plc.latched


# -- clock, bridge errors, the controller's own stops ------------------------------------------------
def test_a_backward_clock_latches(loop):
    loop.activate()
    loop.clock.t -= 0.002  # the keep-alive timer's tick sees the bridge's clock 2 ms behind its last frame
    v = values_of(loop.bridge.protocol, loop.bridge.tick())
    fault = loop.bridge.latch.fault
    assert stopped(v) and fault.reason == "clock_backwards" and "2.0 ms" in fault.detail
    assert loop.bridge.stats["clock_backwards"] == 1 and fault.since == loop.clock.t
    assert_latched(loop, "clock_backwards")


def test_a_controller_fault_latches_the_bridge(loop):
    loop.activate()
    t = loop.clock.t
    loop.bridge.trip("controller:ekf_diverged", "innovation beyond 10 sigma", t)
    assert loop.bridge.stop_reason() == "safety stop: controller:ekf_diverged" and not loop.bridge.enabled
    out, v = loop.step(MOVE)
    frame = loop.trip_frame()
    assert stopped(frame.values) and frame.t - t <= TS + 1e-9 and stopped(v)
    loop.bridge.trip("controller:mpc_infeasible", "", loop.clock.t)  # the first fault stays the one named
    assert loop.bridge.latch.fault.reason == "controller:ekf_diverged" and loop.bridge.latch.counts["controller"] == 2
    assert_latched(loop, "controller:ekf_diverged")


def test_an_unexpected_exception_in_tick_is_caught_and_latched(loop):
    loop.activate()
    t_last = loop.bridge.last_sent_at

    def broken(*args, **kwargs):
        raise KeyError("no such signal")

    loop.bridge.protocol.encode = broken
    assert loop.bridge.tick(loop.clock.t + 0.001) is None  # never raises
    assert loop.bridge.latch.fault.reason == "bridge_error" and "KeyError" in loop.bridge.latch.fault.detail
    assert loop.bridge.output == "latched" and loop.bridge.stats["tx_error"] == 1
    assert loop.bridge.last_sent_at == t_last
    del loop.bridge.protocol.encode
    out, v = loop.step(MOVE)  # the next tick sends the zero (the PLC still holds the frame before)
    assert stopped(v) and loop.bridge.output == "latched"
    assert_latched(loop, "bridge_error")


@pytest.mark.parametrize("bad", [[0.1, float("nan"), 0.0], [float("inf"), 0.0, 0.0], [0.1, 0.2], [0.1, 0.2, 0.3, 0.4],
                                 np.array([True, False, True]), "0.1 0.2 0.3", None],
                         ids=["nan", "inf", "short", "long", "bool", "str", "none"])
def test_a_refused_command_means_zero_at_once_never_the_previous_one(loop, bad):
    loop.activate()
    loop.clock.t += TS
    loop.plc.tick(loop.clock.t)
    with pytest.raises(ValueError, match="3 finite currents"):
        loop.bridge.command(bad, loop.clock.t)
    v = values_of(loop.bridge.protocol, loop.bridge.tick(loop.clock.t))
    assert stopped(v) and loop.bridge.stats["invalid_command"] == 1  # the very next frame
    for _ in range(5):  # no new command: the zero holds, not the command from before, also once it is old
        out, v = loop.step()
        assert stopped(v) and np.all(out.valves == 0.0)
    assert loop.bridge.latch.fault is None  # a zero that ages out is no stop: nothing is driven


def test_a_ragged_command_is_refused_like_any_other(loop):
    loop.activate()
    with pytest.raises(ValueError):
        loop.bridge.command([0.1, [0.2], 0.3], loop.clock.t)
    v = values_of(loop.bridge.protocol, loop.bridge.tick(loop.clock.t))
    if not stopped(v) or loop.bridge.stats["invalid_command"] != 1:
        raise LibraryBug(f"after a refused ragged command the frame carries {currents_of(v)}, enable {v['enable']}")


def test_the_valves_go_live_once_the_command_stream_runs(make_loop):
    """After an enable, COMMAND_STREAK commands fresh on arrival in a row; until then zero with Enable 0 and
    a stale command is no stop. Once it runs, a command timeout is."""
    loop = make_loop(plc={"heartbeat_timeout_s": 0.2})  # the PLC's heartbeat check out of the way
    loop.step()
    assert loop.bridge.enable(loop.clock.t)[0]
    loop.run(RESET_FRAMES, None)
    for _ in range(COMMAND_STREAK - 1):
        out, v = loop.step(CREEP)
        assert stopped(v) and loop.bridge.output == "commands_not_steady"
    for _ in range(5):  # the controller pauses: no stop before the stream ran
        out, v = loop.step()
        assert stopped(v) and loop.bridge.output == "commands_not_steady" and loop.bridge.latch.fault is None
    loop.bridge.command(CREEP, loop.clock.t - 0.1)  # a command already stale on arrival starts the count anew
    for _ in range(COMMAND_STREAK - 1):
        out, v = loop.step(CREEP)
        assert stopped(v) and loop.bridge.output == "commands_not_steady"
    out, v = loop.step(CREEP)
    assert v["enable"] == 1 and loop.bridge.output == "active"
    while loop.bridge.output == "active":
        out, v = loop.step()
    assert stopped(v) and loop.bridge.latch.fault.reason == "command_timeout"


def test_a_valid_command_after_a_refused_one_moves_again(loop):
    loop.activate()
    with pytest.raises(ValueError):
        loop.bridge.command([0.1, float("nan"), 0.0], loop.clock.t)
    out, v = loop.step()
    assert np.all(out.valves == pytest.approx(MOVE, abs=1e-3)) and currents_of(v) == [0.0] * 3
    out, v = loop.step((0.2, 0.2, 0.2))  # a refusal is no latch: the next good command passes
    assert np.all(out.valves == 0.0) and currents_of(v) == pytest.approx([0.2, 0.2, 0.2])
    out, v = loop.step((0.2, 0.2, 0.2))
    assert out.valves == pytest.approx([0.2, 0.2, 0.2], abs=1e-3) and loop.bridge.latch.fault is None


def test_applied_at_is_what_the_plc_reports_applying(loop):
    def scan():
        loop.clock.t += TS
        out = loop.plc.tick(loop.clock.t)
        s = loop.bridge.latest()
        assert s.stamp == loop.clock.t
        return out, s, loop.bridge.applied_at(s)

    out, s, applied = scan()  # before the enable the PLC reports its valves disabled
    assert not s.status.valves_enabled and list(applied) == [0.0] * 3
    loop.activate()
    for currents, tick in (((0.5, -0.4, 0.3), True), ((0.6, -0.3, 0.25), False), ((0.4, 0.0, -0.3), True),
                           (None, True), (None, True)):
        out, s, applied = scan()
        assert out.valves == pytest.approx(applied, abs=1e-3), (currents, tick)
        if currents is not None:
            loop.bridge.command(currents, loop.clock.t)
        if tick:  # else the PC misses this cycle: the next sample's CommandAge points at the frame before
            loop.bridge.tick(loop.clock.t)
            assert loop.bridge.last_sent_at == loop.clock.t
    assert s.status.command_age == 0.0
    loop.bridge.disable()
    loop.bridge.tick(loop.clock.t)
    out, s, applied = scan()
    assert np.all(out.valves == 0.0) and list(applied) == [0.0] * 3
    import dataclasses

    unknown = dataclasses.replace(s, status=dataclasses.replace(s.status, command_age=float("nan")))
    assert loop.bridge.applied_at(unknown) is None  # a PLC without CommandAge
    older = dataclasses.replace(s, status=dataclasses.replace(s.status, valves_enabled=True, command_age=10.0))
    assert loop.bridge.applied_at(older) is None  # before every frame the bridge remembers


# -- bus errors --------------------------------------------------------------------------------------
def factory_of(*items):
    """A bus factory returning (or raising) ``items`` in turn; ``calls`` counts open attempts."""
    items = list(items)

    def factory():
        factory.calls += 1
        item = items.pop(0)
        if isinstance(item, Exception):
            raise item
        return item

    factory.calls = 0
    return factory


def feed(b, clock, k, **status):
    """PLC cycle ``k`` at k * Ts through on_message."""
    clock.t = k * TS
    for msg in sensor_frames(b.protocol, k, **status):
        b.on_message(msg)


def run_active(b, clock, k=0, currents=(0.1, 0.1, 0.1)):
    """Cycles from ``k``, the enable, its Reset frames, commands past the reset grace (inside the dead
    zones: the constant strokes are not frozen); the next cycle's number."""
    feed(b, clock, k)
    done, why = b.enable()
    assert done, why
    for k in range(k + 1, k + 1 + RESET_FRAMES):
        feed(b, clock, k)
        assert values_of(b.protocol, b.tick())["reset"] == 1
    for k in range(k + 1, k + 8):
        feed(b, clock, k)
        b.command(currents)
        v = values_of(b.protocol, b.tick())
    assert b.output == "active" and v["enable"] == 1
    return k + 1


@pytest.mark.parametrize("error", [can.CanOperationError("Transmit buffer full"), RuntimeError("driver bug"),
                                   OSError(105, "No buffer space available")],
                         ids=["CanOperationError", "RuntimeError", "OSError"])
def test_a_failing_send_is_caught_latched_and_the_bus_reopened_with_backoff(cfg, error):
    clock = FakeClock()
    first, good = FakeBus(), FakeBus()
    factory = factory_of(first, can.CanInterfaceNotImplementedError("no such device"), good)
    b = make_bridge(cfg, bus_factory=factory, clock=clock)
    try:
        assert b.start(0.0) and factory.calls == 1
        k = run_active(b, clock)
        t, t_last = clock.t, b.last_sent_at
        first.send_error = error
        b.command((0.1, 0.1, 0.1))
        assert b.tick(t) is None  # never raises: counted, bus closed, reopen in 0.1 s
        h = b.health(t)
        assert (h["tx_error"], h["bus_up"], h["next_reopen_in_s"], h["output"]) == (1, False, 0.1, "bus_down")
        assert first.closed and str(error) in h["last_error"] and b.last_sent_at == t_last
        assert b.latch.fault.reason == "bus:tx_error" and type(error).__name__ in b.latch.fault.detail
        assert b.tick(t + 0.05) is None and factory.calls == 1  # still backing off
        assert b.tick(t + 0.1) is None and factory.calls == 2  # open fails: backoff doubles to 0.2 s
        assert b.health(t + 0.1)["open_failed"] == 1 and b.health(t + 0.1)["next_reopen_in_s"] == pytest.approx(0.2)
        assert b.tick(t + 0.29) is None and factory.calls == 2
        clock.t = t + 0.31
        b.command((0.1, 0.1, 0.1))
        msg = b.tick()  # reopened: stopped, and the data from before the reopen does not count
        assert factory.calls == 3 and b.health()["reopen"] == 1 and b.output == "latched" and stopped(
            values_of(b.protocol, msg))
        assert "no fresh plausible sensor data from the PLC" in b.causes()
        n = b.rx_count
        for frame in sensor_frames(b.protocol, k):  # through the new bus's receive thread
            good.rx.put(frame)
        assert b.wait_rx(n + 4, WAIT) and b.latest().counter == k % 16 and b.latest().stamp == clock.t
        b.command((0.1, 0.1, 0.1))
        assert stopped(values_of(b.protocol, b.tick())) and b.output == "latched"  # fresh data + command: stopped
        assert b.health()["backoff_s"] == b.backoff_min  # data flows again: backoff forgotten
        run_active(b, clock, int(round(clock.t / TS)) + 1)
        assert values_of(b.protocol, good.sent[-1])["boom_current"] == 0.1
    finally:
        b.close()
    assert good.closed


def test_data_from_before_a_reopen_does_not_count(cfg):
    clock, first, second = FakeClock(), FakeBus(), FakeBus()
    b = make_bridge(cfg, bus_factory=factory_of(first, second), clock=clock, reopen_backoff_min_s=0.01)
    try:
        assert b.start(0.0)
        feed(b, clock, 0)
        assert b.causes() == [] and b.latest().counter == 0
        first.send_error = can.CanOperationError("bus error")
        assert b.tick() is None and b.latch.fault.reason == "bus:tx_error"
        clock.t = 0.01
        msg = b.tick()  # reopened 10 ms later: that sample is young, but from the bus before
        assert b.health()["reopen"] == 1 and b.bus_up and stopped(values_of(b.protocol, msg))
        assert b.causes() == ["no fresh plausible sensor data from the PLC"] and not b.enable()[0]
        for frame in sensor_frames(b.protocol, 0):  # the PLC's counter may continue from anywhere, even 0
            b.on_message(frame)
        assert b.latest().counter == 0 and b.latest().seq == 2 and b.causes() == []
    finally:
        b.close()


def test_receive_errors_reopen_the_bus_and_latch(cfg):
    clock = FakeClock()
    bad, good = FakeBus(recv_error=can.CanOperationError("socket closed")), FakeBus()
    b = make_bridge(cfg, bus_factory=factory_of(bad, good), clock=clock)
    try:
        b.start(0.0)
        assert bad.recv_failed.wait(WAIT)
        assert b.tick(0.0) is None and b.health(0.0)["rx_error"] == 1 and not b.bus_up
        assert b.latch.fault.reason == "bus:rx_error" and "socket closed" in b.latch.fault.detail
        msg = b.tick(0.1)
        assert msg is not None and b.bus_up and b.health(0.1)["reopen"] == 1 and stopped(values_of(b.protocol, msg))
        assert b.output == "latched"
        d = b.diagnostics(0.1)
        assert d["counters.rx_error"] == 1 and d["health.bus_up"] is True and "socket closed" in d["health.last_error"]
        assert d["faults.bus"] == 1 and d["health.fault"].startswith("bus:rx_error")
        run_active(b, clock, 11)
    finally:
        b.close()


def test_bus_off_error_frame_closes_and_reopens_the_bus(cfg):
    """Virtual bus only: on vcan the kernel, not a test, owns error frames."""
    rig = Rig(cfg, "virtual")
    try:
        rig.cycle()
        rig.activate()
        rig.inject(can.Message(is_error_frame=True, arbitration_id=CAN_ERR_BUSOFF, data=bytes(8)))
        rig.bridge.command(MOVE, rig.clock.t)
        assert rig.bridge.tick(rig.clock.t) is None  # reported on the next tick, bus closed
        h = rig.bridge.health()
        assert h["bus_off"] == 1 and h["error_frame"] == 1 and h["rx_error"] == 1 and not h["bus_up"]
        assert "bus-off" in h["last_error"] and rig.bridge.latch.fault.reason == "bus:rx_error"
        rig.clock.t += 0.1
        rig.bridge.command(MOVE, rig.clock.t)
        msg = rig.bridge.tick(rig.clock.t)  # reopened after the backoff: stopped
        assert rig.bridge.health()["reopen"] == 1 and stopped(values_of(rig.proto, msg))
        rig.cycle(0.0)
        rig.bridge.command(MOVE, rig.clock.t)
        assert stopped(values_of(rig.proto, rig.bridge.tick(rig.clock.t)))  # fresh data: still stopped
        rig.activate()
    finally:
        rig.close()
    assert rig.bridge.tick(rig.clock.t + 1.0) is None and not rig.bridge.bus_up  # closed means closed
    assert rig.bridge.output == "closed"


def test_start_without_a_bus_keeps_retrying(cfg):
    b = make_bridge(cfg, interface="socketcan", channel="nonexistent-can9",
                    bus_factory=factory_of(OSError("No such device"), OSError("No such device")))
    assert not b.start(0.0) and b.tick(0.05) is None and b.tick(0.1) is None
    assert b.health(0.1)["open_failed"] == 2 and b.output == "bus_down" and "CAN bus down" in b.causes(0.1)
    b.close()


@pytest.mark.parametrize("suffix", [".log", ".blf"])
def test_raw_traffic_log(cfg, kind, tmp_path, suffix):
    path = tmp_path / f"traffic{suffix}"
    r = Rig(cfg, kind, bridge={"log_file": str(path)})
    try:
        r.cycle()
        r.activate((0.1, 0.2, 0.3))
        for _ in range(3):
            r.step((0.1, 0.2, 0.3))
        scans, sent = r.plc.stats["ticks"], r.bridge.stats["tx_frames"]
    finally:
        r.close()
    assert r.bridge.stats["log_error"] == 0 and sent > RESET_FRAMES
    frames = list(can.LogReader(str(path)))
    ids = [m.arbitration_id for m in frames]
    assert ids.count(0x200) == sent and all(ids.count(i) == scans for i in (0x100, 0x101, 0x102, 0x103))
    assert [m.is_rx for m in frames if m.arbitration_id == 0x200] == [False] * sent or suffix == ".blf"


def test_bad_parameters_are_refused():
    from excavator_control.params import ConfigError, config_from_params, installed_sections, merge_sections

    for section, key, value in (("can_bridge", "command_timeout_s", "3.0e-2"), ("/**", "can.max_counter_jump", 9),
                                ("can_bridge", "reopen_backoff_max_s", 0.05)):
        with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
            config_from_params(merge_sections(installed_sections(), {section: {key: value}}))


class PeriodProbe:
    """``on_period`` for a bridge: counts the calls, names their thread, can raise once."""

    def __init__(self):
        self.calls, self.threads, self.raise_next = 0, set(), False
        self.called = threading.Condition()

    def __call__(self):
        with self.called:
            self.calls += 1
            self.threads.add(threading.current_thread().name)
            self.called.notify_all()
        if self.raise_next:
            self.raise_next = False
            raise LibraryBug("on_period")

    def wait(self, n):
        with self.called:
            assert self.called.wait_for(lambda: self.calls >= n, WAIT), f"{self.calls} calls, expected {n}"


@pytest.fixture
def periodic(cfg):
    clock, probe = FakeClock(), PeriodProbe()
    bridge = make_bridge(cfg, interface="virtual", channel=f"test-{uuid.uuid4().hex}-bus", clock=clock,
                         on_period=probe, ts=TS)
    assert bridge.start(0.0)
    yield bridge, clock, probe
    bridge.close()


def test_the_receive_thread_runs_on_period_every_ts_without_frames(periodic):
    """The keep-alive lives in the critical path's thread: due every Ts of the bridge's clock, frames or not."""
    bridge, clock, probe = periodic
    for k in range(1, 6):
        clock.t = k * TS
        probe.wait(k)
    assert probe.calls == 5 and probe.threads == {f"can_bridge rx {bridge.channel}"}
    assert not bridge.period_overdue(clock.t)


def passes(bridge):
    """Returns once the receive thread has been through its loop (and its period check) at least once."""
    n = bridge.rx_count
    with can.Bus(interface="virtual", channel=bridge.channel) as bus:  # its check after the 1st frame has
        for _ in range(2):  # run once the 2nd is handled
            bus.send(can.Message(arbitration_id=0x7FF, data=b""))
        assert bridge.wait_rx(n + 2, WAIT)


def test_after_its_own_stall_the_thread_listens_a_period_then_runs_once_not_a_burst(periodic):
    """Held off for ten periods (the clock jumps during its wait), the thread first listens for one Ts (the
    PLC's frames may be on their way: its own absence is not the PLC's silence), then runs one period."""
    bridge, clock, probe = periodic
    clock.t = 10 * TS
    passes(bridge)
    assert probe.calls == 0
    clock.t += 1.01 * TS
    probe.wait(1)
    clock.t += 0.5 * TS  # half a period on: not due (no catch-up calls)
    passes(bridge)
    assert probe.calls == 1
    clock.t += 0.5 * TS
    probe.wait(2)


def test_a_failing_on_period_is_counted_and_the_thread_goes_on(periodic):
    bridge, clock, probe = periodic
    probe.raise_next = True
    clock.t = TS
    probe.wait(1)
    clock.t = 2 * TS
    probe.wait(2)
    assert bridge.stats["callback_error"] == 1 and bridge.rx_alive()


def test_period_overdue_tells_the_supervisor_when_the_thread_is_gone_or_stuck(periodic, cfg):
    bridge, clock, probe = periodic
    clock.t = TS
    probe.wait(1)
    assert not bridge.period_overdue(clock.t + 9.9 * TS)  # ten periods of grace
    assert bridge.period_overdue(clock.t + 10.1 * TS)  # stuck: no keep-alive for 10 Ts
    bridge.close()
    assert not bridge.rx_alive() and bridge.period_overdue(clock.t)  # gone
    assert make_bridge(cfg, interface="virtual", channel="x-bus").period_overdue(0.0)  # no on_period: the owner ticks


class BlockingProbe(PeriodProbe):
    """Records the frames handled at each call; the first call blocks until ``gate`` is set."""

    def __init__(self):
        super().__init__()
        self.gate, self.counts, self.bridge = threading.Event(), [], None

    def __call__(self):
        self.counts.append(self.bridge.rx_count)
        super().__call__()
        if len(self.counts) == 1:
            assert self.gate.wait(WAIT)  # the thread is busy (a long cycle) while frames queue up


def test_queued_frames_are_handled_before_the_period_runs(cfg):
    """A thread that fell behind first takes what waits in its queue: the period's cycle on the prediction
    must not run for a sample that has arrived."""
    clock, probe = FakeClock(), BlockingProbe()
    bridge = probe.bridge = make_bridge(cfg, interface="virtual", channel=f"test-{uuid.uuid4().hex}-bus",
                                        clock=clock, on_period=probe, ts=TS)
    try:
        assert bridge.start(0.0)
        clock.t = TS
        probe.wait(1)  # the first period runs, and blocks
        with can.Bus(interface="virtual", channel=bridge.channel) as bus:
            for _ in range(10):
                bus.send(can.Message(arbitration_id=0x7FF, data=b""))
        clock.t = 2 * TS  # the next period is due as the thread comes back
        probe.gate.set()
        probe.wait(2)
        assert probe.counts[:2] == [0, 10]
    finally:
        probe.gate.set()
        bridge.close()
