"""The simulated PLC on its own: watchdog, heartbeat, error rate, E-stop, restart and the Reset that clears
them; command checks, sensors, real-time loop and CLI.

The PLC counts its timeouts in whole scans; each test's scans are :meth:`PlcSim.tick` calls at chosen
times (a fake clock), frames are awaited with ``rx_timeout`` (never sleeps).
"""
import sys
import types
import uuid

import can
import numpy as np
import pytest

from excavator_control.can.plc import MODE_ACTIVE, MODE_FAULT, MODE_INIT, MODE_STANDBY, PlcSim, run_realtime
from excavator_control.can.protocol import Protocol, crc8_j1850, e2e_crc
from excavator_control.cli import plc_sim

from conftest import make_plc

WAIT = 2.0
TS = 0.01
CURRENTS = ("boom_current", "arm_current", "bucket_current")


class StubPlant:
    """Stand-in for plant.ExcavatorPlant: stroke integrates current, pressures settable."""

    def __init__(self, cfg=None, scenario=None):
        self.scenario = scenario
        self.strokes = np.array([0.1, 0.2, 0.3])
        self.p_piston = np.array([5.0e6, 6.0e6, 7.0e6])
        self.p_rod = np.array([1.0e6, 2.0e6, 3.0e6])
        self.currents = []

    def step(self, valve_currents_A):
        self.currents.append(valve_currents_A.copy())
        self.strokes = self.strokes + 0.1 * valve_currents_A * 0.01

    def measure(self):
        return types.SimpleNamespace(strokes=self.strokes.copy(), p_piston=self.p_piston.copy(),
                                     p_rod=self.p_rod.copy())


class Pc:
    """The PC end, reduced to sending command frames with a proper counter and a live heartbeat."""

    def __init__(self, bus, proto):
        self.bus, self.proto, self.counter, self.heartbeat = bus, proto, 0, 0

    def frame(self, currents=(0.0, 0.0, 0.0), enable=1, reset=0, counter=None, heartbeat=None, **kw):
        """The next command frame. Each is a new command (Heartbeat toggled) unless ``heartbeat`` is given
        (a PC repeating itself); ``kw`` go to Protocol.encode (strict, crc)."""
        if heartbeat is None:
            self.heartbeat ^= 1
            heartbeat = self.heartbeat
        values = dict(zip(CURRENTS, currents), enable=enable, heartbeat=heartbeat, reset=reset)
        counter = self.counter if counter is None else counter
        self.counter = counter + 1
        return self.proto.encode("command", values, counter, **kw)

    def send(self, *args, bad_crc=False, **kw):
        msg = self.frame(*args, **kw)
        if bad_crc:
            msg.data[7] ^= 0xFF
        self.bus.send(msg)


class Rig:
    def __init__(self, cfg, kind, params=None):
        channel = "vcan0" if kind == "socketcan" else f"plc-{uuid.uuid4().hex}-bus"
        self.plc_bus = can.Bus(interface=kind, channel=channel)
        self.pc_bus = can.Bus(interface=kind, channel=channel)
        self.plant = StubPlant()
        self.plc = make_plc(cfg, self.plant, self.plc_bus, **(params or {}))
        self.pc = Pc(self.pc_bus, self.plc.protocol)

    def command_tick(self, now, *args, **kw):
        """The PC sends one command, the PLC runs one cycle that waits for it."""
        self.pc.send(*args, **kw)
        return self.plc.tick(now, rx_timeout=WAIT)

    def go_active(self, now, currents, ts=TS):
        """Enable 0, then Enable 1 one scan later (the rising edge the valves need); the second scan's output."""
        out = self.command_tick(now, enable=0)
        assert np.all(out.valves == 0.0) and out.status["mode"] == MODE_STANDBY
        out = self.command_tick(now + ts, currents)
        assert out.valves == pytest.approx(currents) and out.status["mode"] == MODE_ACTIVE
        assert out.status["valves_enabled"] == 1
        return out

    def close(self):
        self.plc_bus.shutdown()
        self.pc_bus.shutdown()


@pytest.fixture
def make_rig(cfg, kind):
    rigs = []

    def make(**params):
        rigs.append(Rig(cfg, kind, params))
        return rigs[-1]

    yield make
    for r in rigs:
        r.close()


@pytest.fixture
def rig(make_rig):
    return make_rig()


def stopped(out, fault):
    """Zero valves held, the PLC in Fault with ``fault`` latched (and the valves reported disabled)."""
    return (np.all(out.valves == 0.0) and out.status["mode"] == MODE_FAULT and out.status[fault] == 1
            and out.status["valves_enabled"] == 0)


def test_waits_without_fault_until_the_first_command(rig):
    for k in range(20):
        out = rig.plc.tick(k * 0.01)
        assert np.all(out.valves == 0.0) and out.status["mode"] == MODE_INIT and out.status["fault_watchdog"] == 0
    assert out.status["command_age"] == 0.255 and out.status["watchdog_state"] == 0 and out.sent == 4
    assert not rig.plc.latched


@pytest.mark.parametrize("kw, message", [({"watchdog_timeout_s": 0.0}, "watchdog_timeout_s"),
                                         ({"heartbeat_timeout_s": float("nan")}, "heartbeat_timeout_s"),
                                         ({"ts": -0.01}, "ts"), ({"error_window_s": float("inf")}, "error_window_s")])
def test_bad_timing_parameters_are_refused(cfg, kw, message):
    with pytest.raises(ValueError, match=message):
        PlcSim(cfg.cylinders, StubPlant(), None, **kw)


# -- the valves go live on a rising edge of Enable only ------------------------------------------------
def test_valves_go_live_only_on_a_rising_edge_of_enable_also_after_a_restart(rig):
    for k in range(3):  # Enable 1 from the very first frame: no edge, the valves stay at zero
        out = rig.command_tick(k * TS, (0.4, 0.4, 0.4))
        assert out.commands == 1 and np.all(out.valves == 0.0) and out.status["mode"] == MODE_STANDBY
        assert out.status["valves_enabled"] == 0 and not rig.plc.latched
    assert np.all(np.array(rig.plant.currents) == 0.0)
    rig.go_active(0.03, (0.4, 0.4, 0.4))

    rig.plc.restart()  # a PLC reboot while the PC keeps commanding with Enable 1
    out = rig.plc.tick(0.05)
    assert out.status["mode"] == MODE_INIT and np.all(out.valves == 0.0) and out.status["watchdog_state"] == 0
    for k in range(3):
        out = rig.command_tick(0.06 + k * TS, (0.4, 0.4, 0.4))
        assert out.commands == 1 and np.all(out.valves == 0.0) and out.status["mode"] == MODE_STANDBY
    assert not rig.plc.latched
    out = rig.go_active(0.09, (0.2, 0.2, 0.2))  # Enable 0 first, then the valves follow again
    assert rig.plant.currents[-1] == pytest.approx([0.2, 0.2, 0.2])


# -- watchdog -----------------------------------------------------------------------------------------
@pytest.mark.parametrize("timeout, ts", [(0.05, 0.01), (0.1, 0.01), (0.03, 0.005)])
def test_watchdog_zeroes_within_the_timeout_and_latches_until_reset(make_rig, timeout, ts):
    rig = make_rig(watchdog_timeout_s=timeout, ts=ts, heartbeat_timeout_s=1.0)  # the watchdog alone
    scans = round(timeout / ts) - 1
    assert rig.plc.watchdog_scans == scans
    t0 = ts
    rig.go_active(0.0, (0.4, -0.4, 0.2), ts)
    for k in range(1, scans):  # the PC goes silent; the PLC keeps scanning
        out = rig.plc.tick(t0 + k * ts)
        assert out.valves == pytest.approx([0.4, -0.4, 0.2]) and out.status["fault_watchdog"] == 0, k
        assert out.status["command_age"] == pytest.approx(k * ts)
    out = rig.plc.tick(t0 + scans * ts)  # the zero holds from here: the timeout has not run out yet
    assert scans * ts < timeout
    assert stopped(out, "fault_watchdog") and out.status["watchdog_state"] == 2 and rig.plc.watchdog_tripped
    assert np.all(rig.plant.currents[-1] == 0.0)

    t = t0 + (scans + 1) * ts
    out = rig.command_tick(t, (0.4, 0.4, 0.4))  # valid and enabled: still latched
    assert stopped(out, "fault_watchdog") and out.status["command_age"] == 0.0
    out = rig.command_tick(t + ts, enable=0)  # Enable 0 alone is no Reset
    assert stopped(out, "fault_watchdog")
    out = rig.command_tick(t + 2 * ts, enable=1, reset=1)  # a Reset needs Enable 0
    assert stopped(out, "fault_watchdog")
    out = rig.command_tick(t + 3 * ts, enable=0, reset=1, bad_crc=True)  # and a valid frame
    assert stopped(out, "fault_watchdog") and out.commands == 0
    assert rig.plc.stats["resets"] == 0
    out = rig.command_tick(t + 4 * ts, enable=0, reset=1)
    assert out.status["fault_watchdog"] == 0 and out.status["mode"] == MODE_STANDBY and not rig.plc.latched
    assert out.status["watchdog_state"] == 1 and rig.plc.stats["resets"] == 1 and np.all(out.valves == 0.0)
    t += 4 * ts
    for k in range(1, scans + 1):  # a Reset counts in the scan it arrives: the last frame was one, yet
        out = rig.plc.tick(t + k * ts)  # the watchdog trips again once the PC is silent (also in Standby)
    assert stopped(out, "fault_watchdog")
    t += scans * ts
    out = rig.command_tick(t + ts, enable=0, reset=1)
    assert not rig.plc.latched and rig.plc.stats["resets"] == 2
    out = rig.command_tick(t + 2 * ts, (0.4, 0.4, 0.4))
    assert out.valves[0] == pytest.approx(0.4) and out.status["mode"] == MODE_ACTIVE


@pytest.mark.parametrize("bad", ["crc", "dlc", "stale", "range"])
def test_invalid_commands_do_not_feed_the_watchdog(make_rig, bad):
    rig = make_rig(heartbeat_timeout_s=1.0, error_max_frames=100)  # the watchdog alone
    rig.go_active(0.0, (0.3, 0.3, 0.3))
    last_counter = rig.pc.counter - 1
    for k in range(1, 5):
        if bad == "crc":
            rig.pc.send((0.5, 0.5, 0.5), bad_crc=True)
        elif bad == "dlc":
            good = rig.pc.frame((0.5, 0.5, 0.5))
            rig.pc_bus.send(can.Message(arbitration_id=0x200, is_extended_id=False, data=good.data[:6]))
        elif bad == "stale":
            rig.pc.send((0.5, 0.5, 0.5), counter=last_counter)  # the last good frame's counter, over and over
        else:
            rig.pc.send((1.2, 0.5, 0.5), strict=False)  # 1200 mA: beyond the DBC's 1100 mA
        out = rig.plc.tick(TS + k * TS, rx_timeout=WAIT)
        assert out.commands == 0 and out.status["fault_command"] == 0
        if k < 4:
            assert out.valves == pytest.approx([0.3, 0.3, 0.3]), k  # the last valid command, not the bad one
    assert stopped(out, "fault_watchdog")
    reason = {"crc": "bad_crc", "dlc": "bad_dlc", "stale": "stale_counter", "range": "out_of_range"}[bad]
    assert rig.plc.rejected[reason] == 4


def test_foreign_frames_are_not_a_command_fault(rig):
    rig.go_active(0.0, (0.1, 0.1, 0.1))
    for _ in range(5):
        rig.pc_bus.send(can.Message(arbitration_id=0x7FF, is_extended_id=False, data=bytes(8)))
    out = rig.command_tick(0.02, (0.1, 0.1, 0.1))
    while rig.plc.rejected["unknown_id"] < 5:  # socketcan may deliver them over two reads
        out = rig.command_tick(out.now + TS, (0.1, 0.1, 0.1))
    assert out.status["fault_command"] == 0 and out.status["mode"] == MODE_ACTIVE and not rig.plc.latched


# -- heartbeat ----------------------------------------------------------------------------------------
@pytest.mark.parametrize("timeout", [0.02, 0.03])
def test_a_pc_repeating_its_frame_is_stopped_by_the_heartbeat_check(make_rig, timeout):
    rig = make_rig(heartbeat_timeout_s=timeout)
    scans = round(timeout / TS)
    for k in range(5):  # a disabled PC needs no heartbeat
        out = rig.command_tick(k * TS, enable=0, heartbeat=0)
        assert out.status["mode"] == MODE_STANDBY and out.status["fault_command"] == 0
    rig.go_active(0.05, (0.4, 0.4, 0.4))
    out = rig.plc.tick(0.07)  # one PC cycle late: tolerated
    assert out.valves[0] == pytest.approx(0.4)
    out = rig.command_tick(0.08, (0.4, 0.4, 0.4))  # a new command restarts the count
    assert out.valves[0] == pytest.approx(0.4)
    beat, t = rig.pc.heartbeat, 0.08
    for k in range(1, scans + 1):  # the bridge repeating itself: new counter, frozen heartbeat
        out = rig.command_tick(t + k * TS, (0.4, 0.4, 0.4), heartbeat=beat)
        assert out.commands == 1
        if k < scans:
            assert out.valves[0] == pytest.approx(0.4), k
    assert stopped(out, "fault_command") and out.status["fault_watchdog"] == 0  # valid frames fed the watchdog
    assert np.all(rig.plant.currents[-1] == 0.0)
    t += scans * TS
    out = rig.command_tick(t + TS, (0.4, 0.4, 0.4))  # the controller is back: still latched
    assert stopped(out, "fault_command")
    out = rig.command_tick(t + 2 * TS, enable=0, reset=1)
    assert out.status["mode"] == MODE_STANDBY and not rig.plc.latched
    out = rig.command_tick(t + 3 * TS, (0.4, 0.4, 0.4))
    assert out.valves[0] == pytest.approx(0.4) and out.status["mode"] == MODE_ACTIVE


# -- error rate ---------------------------------------------------------------------------------------
def test_more_than_max_invalid_frames_in_the_window_latch_a_command_fault(rig):
    """error_max_frames = 2 within error_window_s = 0.5 s: the third bad frame within 0.5 s latches."""
    rig.go_active(0.0, (0.3, 0.3, 0.3))
    for t, bad, faulted in ((0.10, True, False), (0.40, True, False), (0.60, False, False),
                            (0.75, True, False),  # 0.10 has left the window: two in it
                            (0.76, True, True)):  # 0.40, 0.75, 0.76: three
        rig.pc.send((0.3, 0.3, 0.3))  # commands keep flowing: no watchdog, no heartbeat fault
        if bad:  # (its heartbeat is the valid frame's: the PLC must see the next one toggle)
            rig.pc.send((0.3, 0.3, 0.3), bad_crc=True, heartbeat=rig.pc.heartbeat)
        out = rig.plc.tick(t, rx_timeout=WAIT)
        while out.commands == 0 or (bad and rig.plc.rejected["bad_crc"] == 0):  # socketcan: two reads
            out = rig.plc.tick(t, rx_timeout=WAIT)
        assert out.status["fault_command"] == int(faulted), t
        assert out.valves[0] == (0.0 if faulted else pytest.approx(0.3)), t
    assert stopped(out, "fault_command") and out.status["fault_watchdog"] == 0 and rig.plc.rejected["bad_crc"] == 4
    out = rig.command_tick(0.77, (0.3, 0.3, 0.3))
    assert stopped(out, "fault_command")
    out = rig.command_tick(0.78, enable=0, reset=1)
    assert not rig.plc.latched and out.status["mode"] == MODE_STANDBY
    rig.pc.send(bad_crc=True)  # the Reset forgot the window: one bad frame is one, not five
    out = rig.command_tick(0.79, enable=0)
    assert out.status["fault_command"] == 0 and rig.plc.rejected["bad_crc"] == 5
    out = rig.command_tick(0.80, (0.3, 0.3, 0.3))
    assert out.valves[0] == pytest.approx(0.3) and out.status["mode"] == MODE_ACTIVE


# -- E2E data IDs ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("crc_of", ["strokes", "status", "plain"])
def test_a_crc_valid_for_another_data_id_is_bad_crc(rig, crc_of):
    proto = rig.plc.protocol
    rig.command_tick(0.0, enable=0)
    good = rig.pc.frame((0.3, 0.3, 0.3))
    body = bytes(good.data[:7])
    crc = crc8_j1850(body) if crc_of == "plain" else e2e_crc(proto.frames[crc_of].data_id, body)
    assert good.data[7] == e2e_crc(proto.frames["command"].data_id, body) != crc
    rig.pc_bus.send(can.Message(arbitration_id=good.arbitration_id, is_extended_id=False, data=body + bytes([crc])))
    out = rig.plc.tick(0.01, rx_timeout=WAIT)
    assert out.commands == 0 and rig.plc.rejected["bad_crc"] == 1 and np.all(out.valves == 0.0)
    rig.pc_bus.send(good)  # the same payload with the command's own data ID in its CRC
    out = rig.plc.tick(0.02, rx_timeout=WAIT)
    assert out.commands == 1 and out.valves == pytest.approx([0.3, 0.3, 0.3])


# -- command handling -----------------------------------------------------------------------------------
def test_valid_commands_are_clipped_to_current_max(rig):
    out = rig.go_active(0.0, (0.5, 0.5, 0.5))
    out = rig.command_tick(0.02, (1.05, -1.1, 0.999))
    assert out.valves == pytest.approx([1.0, -1.0, 0.999])


def test_newest_of_several_queued_commands_wins(rig):
    rig.go_active(0.0, (0.5, 0.5, 0.5))
    rig.pc.send((0.1, 0.1, 0.1))
    rig.pc.send((0.2, 0.2, 0.2))
    out = rig.command_tick(0.02, (0.3, 0.3, 0.3))
    while out.commands < 3:  # socketcan may deliver them over two reads
        more = rig.plc.tick(0.02, rx_timeout=WAIT)
        out = type(out)(**{**out.__dict__, "commands": out.commands + more.commands, "valves": more.valves})
    assert out.valves == pytest.approx([0.3, 0.3, 0.3])


# -- E-stop, and a Reset clears only what has gone -------------------------------------------------------
def test_estop_latches_until_released_and_reset(rig):
    rig.go_active(0.0, (0.5, 0.5, 0.5))
    rig.plc.estop = True
    out = rig.command_tick(0.02, (0.5, 0.5, 0.5))
    assert stopped(out, "fault_estop") and np.all(rig.plant.currents[-1] == 0.0)
    out = rig.command_tick(0.03, enable=0, reset=1)  # a Reset while the cause is present: refused
    assert stopped(out, "fault_estop") and rig.plc.stats["resets"] == 0
    rig.plc.estop = False
    out = rig.command_tick(0.04, (0.5, 0.5, 0.5))  # released: the button's bit goes, the latch holds
    assert np.all(out.valves == 0.0) and out.status["mode"] == MODE_FAULT and out.status["fault_estop"] == 0
    out = rig.command_tick(0.05, enable=0)
    assert out.status["mode"] == MODE_FAULT
    out = rig.command_tick(0.06, enable=0, reset=1)
    assert out.status["mode"] == MODE_STANDBY and not rig.plc.latched and rig.plc.stats["resets"] == 1
    out = rig.command_tick(0.07, (0.5, 0.5, 0.5))
    assert out.valves == pytest.approx([0.5, 0.5, 0.5]) and out.status["mode"] == MODE_ACTIVE


def test_estop_before_the_first_command_is_a_fault_too(rig):
    rig.plc.estop = True
    out = rig.plc.tick(0.0)
    assert stopped(out, "fault_estop") and out.status["watchdog_state"] == 0


# -- clock ----------------------------------------------------------------------------------------------
def test_a_backward_clock_is_held_and_the_scan_counts_go_on(make_rig):
    rig = make_rig(heartbeat_timeout_s=0.02)  # two scans
    rig.go_active(1.0, (0.4, 0.4, 0.4))
    out = rig.command_tick(0.5, (0.4, 0.4, 0.4))  # the clock jumped back half a second
    assert out.now == 1.01 and rig.plc.stats["clock_backwards"] == 1
    assert out.valves[0] == pytest.approx(0.4) and out.status["command_age"] == 0.0
    out = rig.plc.tick(0.51)  # the PC goes silent and the clock is still behind: held, the scans count
    assert out.now == 1.01 and out.valves[0] == pytest.approx(0.4) and rig.plc.stats["clock_backwards"] == 2
    out = rig.plc.tick(0.52)  # second scan without a new command: the heartbeat check, as without the jump
    assert stopped(out, "fault_command") and out.now == 1.01
    out = rig.plc.tick(1.05)  # time moves on again once the clock passes the held value
    assert out.now == 1.05 and rig.plc.stats["clock_backwards"] == 3


# -- sensors --------------------------------------------------------------------------------------------
def read_cycle(bus, proto):
    """The four sensor frames of one scan, decoded, by logical frame name."""
    frames = {}
    while len(frames) < 4:
        m = bus.recv(WAIT)
        assert m is not None, "no sensor frame arrived"
        frames[proto.frame_for(m.arbitration_id).key] = proto.decode(m.arbitration_id, m.data)
    return frames


def test_sensor_frames_carry_the_measurement_before_the_step(rig):
    """Zero-order hold: the frame holds x(k); the valves act over [k, k+1]."""
    proto = rig.plc.protocol
    rig.command_tick(0.0, enable=0)
    read_cycle(rig.pc_bus, proto)
    before = rig.plant.strokes.copy()
    out = rig.command_tick(0.01, (1.0, 0.0, 0.0))
    np.testing.assert_allclose(out.strokes, before)
    assert out.valves[0] == 1.0 and rig.plant.strokes[0] == pytest.approx(before[0] + 0.1 * 1.0 * 0.01)
    frames = read_cycle(rig.pc_bus, proto)
    assert {d.counter for d in frames.values()} == {1}  # one cycle, one counter value
    np.testing.assert_allclose([frames["strokes"].values[f"{j}_stroke"] for j in ("boom", "arm", "bucket")],
                               before, atol=0.5e-5)
    assert frames["rod_pressures"].values["bucket_p_rod"] == 3.0e6
    assert frames["status"].values["mode"] == MODE_ACTIVE and frames["status"].values["valves_enabled"] == 1


def test_saturated_sensor_is_clipped_and_flagged(rig):
    rig.plant.strokes = np.array([-0.002, 0.2, 0.7])
    rig.plant.p_piston = np.array([5.0e7, 6.0e6, 7.0e6])
    out = rig.plc.tick(0.0)
    assert out.strokes == pytest.approx([0.0, 0.2, 0.6]) and out.p_piston[0] == 4.0e7
    assert out.status["fault_sensor"] == 1 and out.sent == 4


@pytest.mark.parametrize("strokes, p_piston, flagged", [
    ((-0.002, 0.2, 0.3), 5.0e6, False),  # 2 mm below 0: within 1 % of the 0.6 m range (a gauge's noise)
    ((0.1, 0.2, 0.605), 5.0e6, False),  # 5 mm beyond 0.6 m
    ((0.1, 0.2, 0.607), 5.0e6, True),  # 7 mm: more than 1 %
    ((0.1, 0.2, 0.3), 4.03e7, False),  # 0.3 MPa beyond 40 MPa: within 1 % (0.4 MPa)
    ((0.1, 0.2, 0.3), 4.05e7, True),
    ((0.1, 0.2, 0.3), -5.0e5, True),
])
def test_fault_sensor_means_clipped_by_more_than_1_percent_of_the_range(rig, strokes, p_piston, flagged):
    rig.plant.strokes = np.array(strokes)
    rig.plant.p_piston = np.array([p_piston, 6.0e6, 7.0e6])
    out = rig.plc.tick(0.0)
    assert out.strokes == pytest.approx(np.clip(strokes, 0.0, 0.6))
    assert out.p_piston[0] == pytest.approx(min(max(p_piston, 0.0), 4.0e7))
    assert out.status["fault_sensor"] == int(flagged) and not rig.plc.latched


def test_broken_sensor_reads_zero_with_the_fault_bit(rig):
    rig.plant.p_rod = np.array([np.nan, 2.0e6, np.inf])
    out = rig.plc.tick(0.0)
    assert out.p_rod.tolist() == [0.0, 2.0e6, 4.0e7] and out.status["fault_sensor"] == 1
    rig.plant.p_rod = np.array([1.0e6, 2.0e6, 3.0e6])  # the PLC reports, the PC latches: no PLC latch here
    assert rig.plc.tick(0.01).status["fault_sensor"] == 0


def test_send_errors_are_counted_not_fatal(cfg):
    class Broken:
        def send(self, msg, timeout=None):
            raise can.CanOperationError("No buffer space available")

        def recv(self, timeout=None):
            return None

    sim = make_plc(cfg, StubPlant(), Broken())
    out = sim.tick(0.0)
    assert out.sent == 0 and sim.stats["tx_error"] == 4 and len(sim.plant.currents) == 1


def test_receive_errors_are_counted_and_the_watchdog_acts(cfg):
    class Broken:
        def __init__(self, frames):
            self.frames = list(frames)

        def send(self, msg, timeout=None):
            pass

        def recv(self, timeout=None):
            if self.frames:
                return self.frames.pop(0)
            raise RuntimeError("driver gone")

    proto = Protocol.from_settings(cfg.protocol)
    pc = Pc(None, proto)
    bus = Broken([pc.frame(enable=0), pc.frame((0.3, 0.3, 0.3))])
    sim = make_plc(cfg, StubPlant(), bus, heartbeat_timeout_s=1.0)
    outs = [sim.tick(k * TS) for k in range(6)]
    assert outs[0].commands == 2 and outs[0].valves == pytest.approx([0.3, 0.3, 0.3])
    assert sim.stats["rx_error"] == 6 and outs[3].valves[0] == pytest.approx(0.3)
    assert stopped(outs[4], "fault_watchdog")  # 4 scans without a valid frame


# -- real-time loop and CLI ----------------------------------------------------------------------------
class FakeTime:
    def __init__(self):
        self.t = 100.0
        self.sleeps = []

    def clock(self):
        return self.t

    def sleep(self, dt):
        self.sleeps.append(dt)
        self.t += dt


class SlowSim:
    def __init__(self, ft, slow_ticks=(), cost=0.001):
        self.ft, self.slow, self.cost, self.ticks, self.stats = ft, set(slow_ticks), cost, [], {"overruns": 0}

    def tick(self, now):
        self.ticks.append(now)
        self.ft.t += 0.035 if len(self.ticks) in self.slow else self.cost


def test_realtime_loop_keeps_absolute_deadlines():
    ft = FakeTime()
    sim = SlowSim(ft)
    n = run_realtime(sim, 0.01, 0.1, clock=ft.clock, sleep=ft.sleep)
    assert n == 10 and sim.stats["overruns"] == 0
    np.testing.assert_allclose(np.diff(sim.ticks), 0.01, atol=1e-9)  # tick cost does not accumulate
    assert all(s == pytest.approx(0.009) for s in ft.sleeps)


def test_realtime_loop_resyncs_after_an_overrun_instead_of_bursting():
    ft = FakeTime()
    sim = SlowSim(ft, slow_ticks={3})
    run_realtime(sim, 0.01, 0.2, clock=ft.clock, sleep=ft.sleep)
    gaps = np.diff(sim.ticks)
    assert sim.stats["overruns"] == 1 and gaps.min() > 0.0099  # no back-to-back catch-up ticks


def test_a_deferred_step_is_the_same_plant_arithmetic(make_rig):
    """tick(step=False) + advance() (the SIL schedule) and tick() give the same frames and plant states;
    a forgotten advance() runs at the next tick, so the plant never skips a sample."""
    runs = []
    for deferred in (False, True):
        rig = make_rig()
        rig.command_tick(0.0, enable=0)
        strokes = []
        for k in range(1, 6):
            rig.pc.send((0.15 * k, -0.2, 0.1))
            out = rig.plc.tick(k * TS, rx_timeout=WAIT, step=not deferred)
            if deferred:
                assert len(rig.plant.currents) == k  # the step of scan k waits (scan 0's ran at this tick)
                if k != 3:  # scan 3: no advance(); the next tick runs it first
                    rig.plc.advance()
            strokes.append((out.strokes.copy(), rig.plant.strokes.copy() if k != 3 or not deferred else None))
        rig.plc.advance()
        runs.append((strokes, np.array(rig.plant.currents), rig.plant.strokes.copy()))
    (s0, c0, y0), (s1, c1, y1) = runs
    np.testing.assert_array_equal(c0, c1)
    np.testing.assert_array_equal(y0, y1)
    for (sent0, after0), (sent1, after1) in zip(s0, s1):
        np.testing.assert_array_equal(sent0, sent1)
        if after1 is not None:
            np.testing.assert_array_equal(after0, after1)


class PhasedSim(SlowSim):
    def __init__(self, ft):
        super().__init__(ft)
        self.events = []

    def tick(self, now, step=True):
        self.events.append(("tick", self.ft.t, step))
        super().tick(now)

    def advance(self):
        self.events.append(("advance", self.ft.t))


def test_realtime_loop_steps_the_plant_at_work_at_of_the_period():
    ft = FakeTime()
    sim = PhasedSim(ft)
    seen = []
    run_realtime(sim, 0.01, 0.05, clock=ft.clock, sleep=ft.sleep, work_at=0.5,
                 on_tick=lambda out: seen.append(ft.t))
    ticks = [t for e, t, *rest in sim.events if e == "tick"]
    advances = [t for e, t, *rest in sim.events if e == "advance"]
    assert [e[0] for e in sim.events] == ["tick", "advance"] * 5 and all(not e[2] for e in sim.events[::2])
    np.testing.assert_allclose(np.diff(ticks), 0.01, atol=1e-9)  # the frames keep their deadlines
    np.testing.assert_allclose(np.array(advances) - np.array(ticks), 0.005, atol=1e-9)
    np.testing.assert_allclose(seen, advances)  # on_tick after the step, not with the frames
    with pytest.raises(ValueError, match="work_at = 1.0 is invalid: allowed 0 <= work_at < 1"):
        run_realtime(sim, 0.01, 0.05, clock=ft.clock, sleep=ft.sleep, work_at=1.0)


@pytest.fixture
def stub_plant_module(monkeypatch):
    """The CLI imports excavator_control.sim.machine lazily; give it the stand-in."""
    made = []
    mod = types.ModuleType("excavator_control.sim.machine")

    def factory(cfg, scenario_file=None):
        made.append(StubPlant(cfg, scenario_file or "simulation.scenario_file"))
        return made[-1]

    mod.simulated_plant = factory
    monkeypatch.setitem(sys.modules, "excavator_control.sim.machine", mod)
    return made


def test_cli_runs_in_real_time_and_logs(cfg, stub_plant_module, tmp_path):
    channel = f"cli-{uuid.uuid4().hex}-bus"
    listener = can.Bus(interface="virtual", channel=channel)
    log = tmp_path / "plc.log"
    try:
        rc = plc_sim.main(["--interface", "virtual", "--channel", channel, "--duration", "0.1", "--log", str(log)])
        assert rc == 0 and stub_plant_module and stub_plant_module[0].scenario is not None
        frames = []
        while (m := listener.recv(0.0)) is not None:
            frames.append(m)
    finally:
        listener.shutdown()
    assert 5 * 4 <= len(frames) <= 12 * 4  # ~10 cycles of 4 frames in 0.1 s
    proto = Protocol()
    assert {proto.frame_for(m.arbitration_id).key for m in frames} == {"strokes", "piston_pressures",
                                                                       "rod_pressures", "status"}
    assert len(list(can.LogReader(str(log)))) == len(frames)


def test_cli_reports_a_bad_config(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("nothing: here\n")
    assert plc_sim.main(["--config", str(bad), "--interface", "virtual", "--channel", "x"]) == 2
    assert "ros__parameters" in capsys.readouterr().err
