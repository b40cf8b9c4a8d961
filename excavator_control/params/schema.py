"""The parameter schema: type, range, description, owner and change rule of every key.

One table for every key of ``config/excavator.yaml``: :func:`check_value` validates a value
against it for ``load_config`` (no ROS), for the ROS parameter descriptors and the set-parameters
callbacks, and for the CAN bridge and the simulated PLC; so all of them refuse the same values
with the same message shape ("parameter 'key' = value is invalid: allowed ...").

Owners. The ``/**`` section holds the *physical* keys several nodes read (sampling, supply
pressure, kinematics, cylinders, linkage, the CAN protocol, the simulated machine). Every node
declares only the groups of :data:`USES` it reads, and declares them **read-only**: they come from
the one params file at start and cannot diverge between nodes at runtime (restart to change the
machine). Tuning keys have one owner each and live in that node's section: ``mpc.*`` in
``controller`` (live: the solvers are rebuilt, u(k-1) carried over), ``ekf.*`` in ``estimator``
(live: the filters are rebuilt), ``trajectory_file`` in ``planner`` (live: a new path from the
estimated strokes, :func:`~excavator_control.planning.runtime.change_path`). Defaults are the
installed ``config/excavator.yaml``; this table holds no values.
"""
from __future__ import annotations

import fnmatch
import math
from dataclasses import dataclass
from typing import Any, Mapping

JOINTS = ("boom", "arm", "bucket")  # the cylinders this package controls, in this order
LINKS = ("swing", "boom", "arm", "bucket")  # Table 1 rows
SHARED = "/**"
NODES = ("controller", "estimator", "planner", "can_bridge", "plc_sim", "excite", "view")
SIGNALS = ("prbs", "multisine", "ramp", "steps")  # the identification experiment's excitation signals

# When a change takes effect (shown in the ROS parameter description).
LIVE, NEXT_CONFIGURE, READ_ONLY = "live", "next configure", "read-only"


class ConfigError(ValueError):
    """A configuration value is missing, of the wrong type, or out of range."""


@dataclass(frozen=True)
class Spec:
    """Type and allowed range of one parameter (a dotted key, ``*`` matches one name)."""

    kind: type
    lo: float | None = None
    hi: float | None = None
    length: int | None = None  # arrays: required length
    choices: tuple[str, ...] | None = None
    description: str = ""
    applies: str = READ_ONLY  # LIVE, NEXT_CONFIGURE or READ_ONLY


def _float(lo, hi, description, applies=READ_ONLY):
    return Spec(float, lo, hi, description=description, applies=applies)


# -- "/**": the machine, read by several nodes, read-only at runtime ---------------------------------
SHARED_SPECS: dict[str, Spec] = {
    "sample_time_s": _float(1e-3, 0.1, "control sample time Ts, the PLC cycle [s]"),
    "supply_pressure_pa": _float(1e6, 4e7, "pump supply pressure Ps [Pa]"),
    "kinematics.*.a_m": _float(0.0, 10.0, "D-H link length a [m] (Table 1)"),
    "kinematics.*.d_m": _float(-5.0, 5.0, "D-H offset d [m] (Table 1)"),
    "kinematics.*.alpha_deg": _float(-180.0, 180.0, "D-H twist alpha [deg] (Table 1)"),
    "kinematics.*.theta_min_deg": _float(-180.0, 180.0, "joint lower limit [deg] (Table 1)"),
    "kinematics.*.theta_max_deg": _float(-180.0, 180.0, "joint upper limit [deg] (Table 1)"),
    "hydraulics.*.model_a": Spec(list, 0.0, 1e12, length=7, description="a1..a7 of eq. (9); a7 per mA"),
    "hydraulics.*.dead_zone_ma": _float(0.0, 900.0, "valve dead zone [mA] (Table 4)"),
    "hydraulics.*.area_ratio": _float(0.05, 1.0, "rod/piston area ratio"),
    "hydraulics.*.stroke_min_m": _float(0.0, 5.0, "stroke lower limit [m] (Table 4)"),
    "hydraulics.*.stroke_max_m": _float(0.01, 5.0, "stroke upper limit [m] (Table 4)"),
    "hydraulics.*.speed_max_m_s": _float(1e-3, 5.0, "cylinder speed limit [m/s] (Table 4)"),
    "hydraulics.*.load_pressure_max_pa": _float(1e5, 4e7, "|P_L| limit [Pa] (Table 4)"),
    "hydraulics.*.current_max_ma": _float(1.0, 5000.0, "|valve current| limit [mA] (Table 4)"),
    "hydraulics.*.current_rate_max_ma": _float(0.1, 5000.0, "|delta u| per sample [mA] (Table 4)"),
    "model.sign_width_velocity_m_s": _float(1e-5, 0.1, "tanh width of sgn(velocity) in the controller's model"),
    "model.sign_width_current_ma": _float(1e-3, 100.0, "tanh width of sgn(current) in the controller's model"),
    "model.substeps": Spec(int, 1, 100, description="Rosenbrock substeps per Ts of the controller's model"),
    "model.dead_zone_handover_ma": _float(0.01, 500.0, "dead-zone compensation hand-over band [mA] (model input)"),
    "model.actuation_delay_samples": Spec(int, 0, 5, description=(
        "samples from the measurement a command is computed from to the PLC cycle that applies it (1: the PLC"
        " reads commands at the start of its next scan); the EKF and the MPC prediction account for it")),
    "linkage.*.type": Spec(str, choices=("triangle", "table"), description="linkage model"),
    "linkage.*.r1_m": _float(1e-3, 10.0, "triangle: pivot 1 distance from the joint axis [m]"),
    "linkage.*.r2_m": _float(1e-3, 10.0, "triangle: pivot 2 distance from the joint axis [m]"),
    "linkage.*.phi0_deg": _float(-360.0, 360.0, "triangle: pivot angle offset [deg] (fit_triangle)"),
    "linkage.*.retracted_length_m": _float(1e-3, 20.0, "triangle: pin-to-pin length at stroke 0 [m]"),
    "linkage.*.calibration_angle_deg": Spec(list, -180.0, 180.0, description=(
        "table: joint angles [deg], strictly increasing, covering the joint range")),
    "linkage.*.calibration_stroke_m": Spec(list, -5.0, 5.0, description=(
        "table: strokes [m] at those angles (beyond the joint range they may leave the stroke range)")),
    "can.dbc_file": Spec(str, description="DBC file; empty: the installed config/excavator.dbc"),
    "can.frames.*": Spec(str, description="DBC message of a logical frame"),
    "can.frame_ids.*": Spec(int, -1, 0x1FFFFFFF, description="CAN ID of a logical frame (decimal); -1: the DBC's"),
    "can.signals.*": Spec(str, description="DBC signal of a logical signal; empty drops an optional one"),
    "can.max_counter_jump": Spec(int, 1, 7, description="rolling-counter jump accepted (lost frames)"),
    "can.data_ids.*": Spec(int, 0, 0xFFFF, description=(
        "E2E data ID of a logical frame, covered by its CRC (both ends must agree)")),
    "simulation.scenario_file": Spec(str, description="simulated plant scenario; empty: the installed nominal"),
    "simulation.trajectory_file": Spec(str, description=(
        "waypoint file whose first sample is the simulated machine's start pose; empty: the installed excavation")),
    "simulation.start_at_trajectory": Spec(bool, description=(
        "start the simulated machine at the first trajectory sample (false: the scenario's strokes)")),
    "simulation.watchdog_timeout_s": _float(1e-3, 10.0, "simulated PLC: no valid command this long -> valves zero"),
    "simulation.heartbeat_timeout_s": _float(1e-3, 10.0, "simulated PLC: enabled and no new command (Heartbeat"
                                             " toggle) this long -> valves zero, latched"),
    "simulation.excitation_joint": Spec(str, choices=("", *JOINTS), description=(
        "start the simulated machine at the identification pose of this joint (it at mid-stroke, the bucket"
        " tip in the air, as excavator-excite starts); empty: start_at_trajectory decides")),
}

_LINKAGE_KEYS = {"triangle": ("r1_m", "r2_m", "phi0_deg", "retracted_length_m"),
                 "table": ("calibration_angle_deg", "calibration_stroke_m")}

# Which shared groups each node reads (and so declares, read-only).
USES: dict[str, tuple[str, ...]] = {
    "controller": ("sample_time_s", "supply_pressure_pa", "hydraulics", "model"),
    "estimator": ("sample_time_s", "supply_pressure_pa", "hydraulics", "model"),
    "planner": ("sample_time_s", "supply_pressure_pa", "kinematics", "hydraulics", "model", "linkage"),
    "can_bridge": ("sample_time_s", "supply_pressure_pa", "hydraulics", "can"),
    "plc_sim": ("sample_time_s", "supply_pressure_pa", "kinematics", "hydraulics", "model", "linkage", "can",
                "simulation"),
    "excite": ("sample_time_s", "supply_pressure_pa", "hydraulics", "model"),
    "view": ("kinematics", "hydraulics", "linkage"),  # the robot description
}

# -- per-node sections: each key has exactly one owner ------------------------------------------------
_BUS = {
    "interface": Spec(str, description="python-can interface: socketcan, virtual, ...", applies=NEXT_CONFIGURE),
    "channel": Spec(str, description="CAN channel, e.g. can0, vcan0", applies=NEXT_CONFIGURE),
    "bitrate": Spec(int, 10000, 1000000, description="bit rate [bit/s] (socketcan: set it with `ip link`)",
                    applies=NEXT_CONFIGURE),
}

NODE_SPECS: dict[str, dict[str, Spec]] = {
    "controller": {
        "controller_type": Spec(str, choices=("anmpc", "lmpc"), applies=LIVE, description=(
            "MPC variant; switching at runtime is bumpless (u(k-1) kept)")),
        "estimate_timeout_s": _float(1e-3, 1.0, "state estimate older than this -> zero valve current [s]", LIVE),
        "mpc.prediction_horizon": Spec(int, 1, 100, description="Np", applies=LIVE),
        "mpc.control_horizon": Spec(int, 1, 100, description="Nm (<= Np)", applies=LIVE),
        "mpc.soft_constraint_weight": _float(1.0, 1e9, "exact (L1) penalty on the state-limit slack", LIVE),
        "mpc.soft_constraint_quadratic_weight": _float(1e-6, 1e9, "quadratic penalty on the slack", LIVE),
        "mpc.osqp_max_iter": Spec(int, 10, 100000, description="OSQP iteration limit", applies=LIVE),
        "mpc.osqp_eps_abs": _float(1e-12, 1e-1, "OSQP absolute tolerance", LIVE),
        "mpc.osqp_eps_rel": _float(1e-12, 1e-1, "OSQP relative tolerance", LIVE),
        "mpc.*.q": _float(0.0, 1e12, "tracking weight on the normalized stroke error", LIVE),
        "mpc.*.w": _float(1e-9, 1e12, "weight on the normalized delta u", LIVE),
        "mpc.lmpc.use_disturbance": Spec(bool, description="LMPC uses the EKF disturbance estimate", applies=LIVE),
        "mpc.predict_actuation_delay": Spec(bool, applies=LIVE, description=(
            "start the MPC from the estimate predicted through the commands still on their way to the valves"
            " (model.actuation_delay_samples) and track the reference from then on")),
        "mpc.lmpc.*.x0": Spec(list, -1e8, 1e8, length=3, description=(
            "LMPC linearization state [stroke m, velocity m/s, load pressure Pa], eq. (28)"), applies=LIVE),
        "mpc.lmpc.*.u0_ma": _float(-5000.0, 5000.0, "LMPC linearization input [mA]", LIVE),
        "governor.enabled": Spec(bool, applies=LIVE, description=(
            "path-following: the reference slows along the path when a cylinder cannot keep up (false:"
            " time-indexed)")),
        "governor.load_pressure_start": _float(0.0, 2.0, "governor: |P_L|/load_pressure_max where slowing starts",
                                               LIVE),
        "governor.load_pressure_stop": _float(0.0, 2.0, (
            "governor: |P_L|/load_pressure_max where the path stops (> load_pressure_start)"), LIVE),
        "governor.input_start": _float(0.0, 2.0, "governor: |u|/input_max where slowing starts", LIVE),
        "governor.input_stop": _float(0.0, 2.0, "governor: |u|/input_max where the path stops (> input_start)",
                                      LIVE),
        "governor.error_start_m": _float(0.0, 1.0, "governor: |stroke error| where slowing starts [m]", LIVE),
        "governor.error_stop_m": _float(1e-6, 1.0, (
            "governor: |stroke error| where the path stops [m] (> error_start_m)"), LIVE),
        "governor.rate_down_per_s": _float(1e-3, 1e3, "governor: fastest fall of the path rate [1/s]", LIVE),
        "governor.rate_up_per_s": _float(1e-3, 1e3, "governor: fastest rise of the path rate [1/s]", LIVE),
    },
    "estimator": {
        "measurement_timeout_s": _float(1e-3, 1.0, (
            "cylinder states older than this: stale (no estimate; the filter re-initializes) [s]"), LIVE),
        "ekf.gate_probability": _float(0.5, 1.0 - 1e-12, "outlier gate probability (chi-square)", LIVE),
        "ekf.disturbance_enabled": Spec(bool, description="estimate a lumped load-pressure disturbance",
                                        applies=LIVE),
        "ekf.*.process_std": Spec(list, 0.0, 1e9, length=3, description="Q_F std per state per sample",
                                  applies=LIVE),
        "ekf.*.measurement_std": Spec(list, 1e-12, 1e9, length=2, description="R_F std [m, Pa]", applies=LIVE),
        "ekf.*.disturbance_std_pa": _float(0.0, 1e8, "disturbance random walk std per sample [Pa]", LIVE),
    },
    "planner": {
        "trajectory_file": Spec(str, applies=LIVE, description=(
            "waypoint file; empty: the installed config/trajectories/typical_excavation.yaml. Set while a"
            " path runs: validated as at start, then it starts now from the estimated strokes (refused: the"
            " old path goes on)")),
        "autostart": Spec(bool, applies=NEXT_CONFIGURE, description=(
            "start the trajectory once the machine, the estimator and an active controller are up")),
        "start_delay_s": _float(0.0, 60.0, (
            "the trajectory starts this long after ~/start [s]; the controller holds the first sample"), LIVE),
    },
    "can_bridge": {
        **_BUS,
        "command_timeout_s": _float(1e-3, 1.0, "no fresh valve command this long -> zero current, Enable 0 [s]",
                                    NEXT_CONFIGURE),
        "sensor_timeout_s": _float(1e-3, 1.0, "strokes/pressures older than this -> zero current, Enable 0 [s]",
                                   NEXT_CONFIGURE),
        "reopen_backoff_min_s": _float(1e-3, 60.0, "failed bus: first reopen after this [s], doubling",
                                       NEXT_CONFIGURE),
        "reopen_backoff_max_s": _float(1e-3, 600.0, "longest reopen backoff [s] (>= reopen_backoff_min_s)",
                                       NEXT_CONFIGURE),
        "log_file": Spec(str, description="raw CAN log (*.log candump, *.blf); empty: off", applies=NEXT_CONFIGURE),
        "error_max_frames": Spec(int, 0, 1000, applies=NEXT_CONFIGURE, description=(
            "more bad sensor frames (DLC, CRC, range) than this within error_window_s stop the machine")),
        "error_window_s": _float(0.01, 60.0, "sliding window of the link's error-rate monitor [s]", NEXT_CONFIGURE),
        "realtime_priority": Spec(int, 0, 99, applies=NEXT_CONFIGURE, description=(
            "SCHED_FIFO priority of the receive thread, which runs the one-process control cycle; 0: off"
            " (needs CAP_SYS_NICE or `ulimit -r`; a warning, not a failure, when refused)")),
        "cpu_affinity": Spec(str, applies=NEXT_CONFIGURE, description=(
            "CPUs the control process runs on, comma-separated (e.g. \"1\" with isolcpus=1); empty: all")),
        "chamber_pressures_every": Spec(int, 1, 1000, applies=NEXT_CONFIGURE, description=(
            "publish /excavator/chamber_pressures every Nth PLC cycle (1: every cycle); for observers only:"
            " the load pressures on cylinder_states, the EKF and the MPC take every cycle")),
    },
    "plc_sim": {
        **{k: Spec(s.kind, s.lo, s.hi, description=s.description, applies=READ_ONLY) for k, s in _BUS.items()},
    },
    # The identification experiment (identification.excitation, paper §2.4); 0 (a stroke < 0) picks the
    # default the description names. Everything applies at the next configure: one run, one setting.
    "excite": {
        "joint": Spec(str, choices=JOINTS, description="the joint that moves; the others hold",
                      applies=NEXT_CONFIGURE),
        "signal": Spec(str, choices=SIGNALS, applies=NEXT_CONFIGURE, description=(
            "prbs (estimation), multisine (eq. 11, validation), ramp (the dead zone), steps")),
        "duration_s": _float(0.0, 3600.0, (
            "signal duration [s]; 0: prbs 60, multisine 30, steps 32, ramp 4 x its peak / ramp rate"), NEXT_CONFIGURE),
        "amplitude_ma": _float(0.0, 1000.0, (
            "excitation amplitude [mA] (model input); 0: 200 mA, less where the configured model would leave half"
            " the speed limit or 80 % of the P_L limit"), NEXT_CONFIGURE),
        "clock_period_s": _float(1e-3, 10.0, "PRBS bit length [s]", NEXT_CONFIGURE),
        "order": Spec(int, 0, 32, applies=NEXT_CONFIGURE, description=(
            "PRBS register length [bits], 3..32; 0: the smallest covering the duration")),
        "seed": Spec(int, 0, 2**32 - 1, description="PRBS start state", applies=NEXT_CONFIGURE),
        "multisine_scale": _float(0.0, 5.0, "factor on eq. (11); 0: amplitude / 200 mA", NEXT_CONFIGURE),
        "ramp_rate_ma_s": _float(0.0, 1000.0, (
            "dead-zone ramp slope [mA/s]; 0: from duration_s, else 20 mA/s"), NEXT_CONFIGURE),
        "operating_stroke_m": _float(-1.0, 5.0, (
            "stroke the moving joint holds [m]; < 0: the stroke it has when the experiment starts"), NEXT_CONFIGURE),
        "hold_bandwidth_rad_s": _float(0.0, 50.0, "stroke-holding loop bandwidth [rad/s]", NEXT_CONFIGURE),
        "hold_integral_time_s": _float(0.0, 1e4, "holding loop integral time [s]; 0: none", NEXT_CONFIGURE),
        "guard_band_fraction": _float(0.0, 0.45, (
            "stop when a stroke is within this fraction of its range of a limit"), NEXT_CONFIGURE),
        "pressure_guard_fraction": _float(0.05, 1.0, (
            "stop when |P_L| reaches this fraction of load_pressure_max_pa (Table 4)"), NEXT_CONFIGURE),
        "measurement_timeout_s": _float(1e-3, 1.0, "older cylinder states -> zero valve current [s]", NEXT_CONFIGURE),
        "ramp_motion_m": _float(1e-4, 0.1, "a ramp direction ends once the stroke moved this far [m]",
                                NEXT_CONFIGURE),
        "start_delay_s": _float(0.0, 60.0, (
            "the signal starts this long after the bridge passes commands [s] (its command stream settles;"
            " zero current until then)"), NEXT_CONFIGURE),
        "tail_s": _float(0.0, 10.0, (
            "after the run ends, the held strokes are published this long (the recorded zero-current tail) [s]"),
            NEXT_CONFIGURE),
        "exit_when_done": Spec(bool, applies=NEXT_CONFIGURE, description=(
            "exit the process after the run and its tail (0: done, 1: a guard or a stop ended it); the"
            " identify launch then shuts down and the bag closes")),
    },
    "view": {
        "trail_window_s": _float(0.1, 600.0, "measured tip trail: how far back it reaches [s]", LIVE),
        "trail_period_s": _float(0.01, 10.0, (
            "measured tip trail: one point per this much measurement time, and the trail is re-sent when one is"
            " added [s] (<= trail_window_s)"), LIVE),
    },
}


def linkage_keys(kind: str) -> tuple[str, ...]:
    """The keys of a ``linkage.<joint>`` group of type ``kind`` (besides ``type``)."""
    return _LINKAGE_KEYS[kind]


def spec_for(key: str, specs: Mapping[str, Spec] | None = None) -> Spec | None:
    """The spec whose pattern matches the dotted ``key`` (exact keys before wildcards)."""
    specs = SHARED_SPECS if specs is None else specs
    if key in specs:
        return specs[key]
    for pattern, spec in specs.items():
        if "*" in pattern and key.count(".") == pattern.count(".") and fnmatch.fnmatchcase(key, pattern):
            return spec
    return None


def owner_spec(node: str, key: str) -> Spec | None:
    """The spec of ``key`` as ``node`` declares it (None: the node does not declare it)."""
    own = spec_for(key, NODE_SPECS[node])
    if own is not None:
        return own
    if key.split(".", 1)[0] in USES[node]:
        return spec_for(key, SHARED_SPECS)
    return None


def fail(key: str, value: Any, allowed: str, error: type[Exception] = ConfigError,
         noun: str = "parameter") -> Exception:
    """The one message shape of a refused value."""
    return error(f"{noun} '{key}' = {value!r} is invalid: allowed {allowed}")


def check_value(key: str, value: Any, spec: Spec | None = None, *, error: type[Exception] = ConfigError,
                noun: str = "parameter", strict: bool = False) -> Any:
    """Validate one value against its spec; return it normalized.

    ``strict`` (params files, ROS parameters): a float key needs a float, as ROS 2 refuses an integer
    for a double parameter; otherwise (scenario files) an integer is taken as a float. ``error`` and
    ``noun`` let other files report in their own terms.
    """
    spec = spec or spec_for(key)
    if spec is None:
        raise error(f"{noun} '{key}' is unknown")

    def bad(allowed: str) -> Exception:
        return fail(key, value, allowed, error, noun)

    rng = f"[{spec.lo}, {spec.hi}]"
    if spec.kind is bool:
        if not isinstance(value, bool):
            raise bad("true or false")
        return value
    if spec.kind is str:
        if not isinstance(value, str) or (spec.choices and value not in spec.choices):
            raise bad(f"one of {list(spec.choices or [])}" if spec.choices else "a string")
        return value
    if spec.kind is list:
        if isinstance(value, tuple) or type(value).__name__ in ("array", "ndarray"):
            value = list(value)
        if not isinstance(value, list):
            raise bad("a list")
        if spec.length is not None and len(value) != spec.length:
            raise bad(f"a list of {spec.length} numbers")
        out = []
        for v in value:
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise bad(f"finite numbers in {rng}")
            if strict and not isinstance(v, float):
                raise bad(f"floats in {rng}, each written with a dot (ROS 2 refuses integers in a double array)")
            if (spec.lo is not None and v < spec.lo) or (spec.hi is not None and v > spec.hi):
                raise bad(f"every element in {rng}")
            out.append(float(v))
        return out
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise bad(f"a number in {rng}")
    if spec.kind is int and not (isinstance(value, int) or (not strict and float(value).is_integer())):
        raise bad(f"an integer in {rng}")
    if strict and spec.kind is float and not isinstance(value, float):
        raise bad(f"a float in {rng}, written with a dot (ROS 2 refuses an integer for a double parameter)")
    if not math.isfinite(value) or (spec.lo is not None and value < spec.lo) or (
            spec.hi is not None and value > spec.hi):
        raise bad(rng)
    return spec.kind(value)
