# excavator_control — the single source of truth for the machine and the controllers.
#
# This is a ROS 2 parameters file: `ros2 launch ... params_file:=...` feeds it to the nodes, and
# excavator_control.params.load_config() reads and validates the same file without ROS. A params
# file of your own only needs the keys it changes: both read it on top of this installed file.
#
# Owners. "/**" holds the machine: keys several nodes read; every node declares the groups it reads,
# read-only (they cannot diverge between nodes at runtime: restart to change the machine). Tuning
# has one owner each, in that node's section: mpc in controller, ekf in estimator.
#
# Units: SI everywhere (m, m/s, Pa, s, rad) except valve currents, which are in mA as in the paper
# (keys end in _ma); they become amperes in one place (excavator_control.params.config.MA).
# Every array is all-floats or all-ints or all-strings: ROS 2 refuses mixed arrays.

/**:
  ros__parameters:
    sample_time_s: 0.01                 # Ts, paper §4.2
    # ASSUMPTION: the paper does not give the supply pressure; 20 MPa is typical for a 1.7 t excavator.
    supply_pressure_pa: 2.0e+7

    # D-H parameters, paper Table 1. theta ranges in degrees.
    kinematics:
      swing:  {a_m: 0.65,  d_m: 0.82, alpha_deg: 90.0, theta_min_deg: -180.0, theta_max_deg: 180.0}
      boom:   {a_m: 1.8,   d_m: 0.0,  alpha_deg: 0.0,  theta_min_deg: -56.1,  theta_max_deg: 65.5}
      arm:    {a_m: 0.95,  d_m: 0.0,  alpha_deg: 0.0,  theta_min_deg: -154.0, theta_max_deg: -30.0}
      bucket: {a_m: 0.535, d_m: 0.0,  alpha_deg: 0.0,  theta_min_deg: -118.5, theta_max_deg: -44.5}

    # Cylinder model, paper eq. (9) with Tables 2-3, and the limits of Table 4.
    # model_a = [a1 .. a7]; a7 is in the paper's unit, (Pa^0.5 / s) per mA.
    # area_ratio = rod-side / piston-side annulus area (load pressure P_L = p_piston - area_ratio * p_rod);
    # ASSUMPTION: not given in the paper, 0.6 is typical.
    hydraulics:
      boom:
        model_a: [0.0, 53.3, 2.5e-5, 5.0, 1.05e+10, 63.16, 8.21e+3]
        dead_zone_ma: 300.0
        area_ratio: 0.6
        stroke_min_m: 0.0
        stroke_max_m: 0.38
        speed_max_m_s: 0.3
        load_pressure_max_pa: 1.5e+7
        current_max_ma: 1000.0
        current_rate_max_ma: 100.0
      arm:
        model_a: [0.0, 89.17, 3.67e-5, 8.33, 1.05e+10, 71.77, 9.33e+3]
        dead_zone_ma: 220.0
        area_ratio: 0.6
        stroke_min_m: 0.0
        stroke_max_m: 0.445
        speed_max_m_s: 0.5
        load_pressure_max_pa: 1.2e+7
        current_max_ma: 1000.0
        current_rate_max_ma: 100.0
      bucket:
        model_a: [0.0, 133.75, 1.65e-6, 12.5, 1.05e+10, 81.33, 1.047e+4]
        dead_zone_ma: 200.0
        area_ratio: 0.6
        stroke_min_m: 0.0
        stroke_max_m: 0.352
        speed_max_m_s: 0.5
        load_pressure_max_pa: 1.2e+7
        current_max_ma: 1000.0
        current_rate_max_ma: 100.0

    # The controller's (not the plant's) model: sgn() smoothed as tanh(v / width) so that
    # its Jacobians exist at zero (trap 4). The plant keeps the true sgn.
    model:
      sign_width_velocity_m_s: 0.02
      sign_width_current_ma: 2.0
      substeps: 1                      # linearly implicit Euler substeps per Ts (stable for any)
      # The controller compensates the dead zone as i = u + dz*ramp(u / band) and the estimator
      # inverts exactly that: one band for both.
      dead_zone_handover_ma: 5.0
      # A command computed from the sample of PLC cycle k reaches the valves in cycle k + this: the PLC
      # reads commands at the start of its scan, after it sent that sample. The EKF feeds its model the
      # input that was really applied, the MPC predicts the state to the instant its command acts.
      actuation_delay_samples: 1

    # Cylinder linkage: joint angle <-> stroke. Retracted end (stroke 0): boom down (theta2 min),
    # arm out (theta3 max), bucket open (theta4 max); extending raises the boom, pulls the arm in,
    # curls the bucket.
    linkage:
      # type: triangle -- cylinder between pivots at r1_m, r2_m from the joint axis, pivot angle
      #   gamma = sigma*theta + phi0 (sigma +1 boom, -1 arm/bucket), L = sqrt(r1^2 + r2^2 - 2 r1 r2 cos gamma),
      #   stroke = L - retracted_length_m.
      #   ASSUMPTION: r1_m, r2_m are not in the paper (plausible for a 1.7 t machine); phi0_deg and
      #   retracted_length_m come from excavator_control.linkage.fit_triangle(joint, r1, r2) so that the
      #   Table 1 angle range maps onto exactly [stroke_min_m, stroke_max_m].
      # type: table -- your machine's calibration, e.g.
      #   bucket: {type: table, calibration_angle_deg: [-118.5, -90.0, -60.0, -44.5],
      #            calibration_stroke_m: [0.352, 0.21, 0.07, 0.0]}
      #   angles strictly increasing and covering the joint range; floats only, written with a dot.
      boom:   {type: triangle, r1_m: 0.22, r2_m: 0.8, phi0_deg: 85.796251412654, retracted_length_m: 0.618571174016}
      arm:    {type: triangle, r1_m: 0.26, r2_m: 0.88, phi0_deg: 4.061253799617, retracted_length_m: 0.680372094512}
      bucket: {type: triangle, r1_m: 0.3, r2_m: 0.75, phi0_deg: 2.860533363122, retracted_length_m: 0.589642025072}

    # CAN protocol of the PC <-> PLC link (excavator_control/can/protocol.py), read by can_bridge and
    # plc_sim. To use your PLC's DBC, point dbc_file at it and map the logical names on the left to
    # its message/signal names; "" drops an optional signal (fault_command, fault_sensor, fault_estop,
    # watchdog_state, valves_enabled, command_age, heartbeat). Units come from the DBC's unit strings
    # (m/mm, Pa/kPa/bar, A/mA, s/ms).
    can:
      max_counter_jump: 3               # up to 2 lost frames are counted but accepted; more: rejected
      dbc_file: ""                      # empty: the installed config/excavator.dbc
      frames:
        strokes: PlcStrokes
        piston_pressures: PlcPistonPressures
        rod_pressures: PlcRodPressures
        status: PlcStatus
        command: PcValveCommand
      frame_ids:                        # decimal (0x100 = 256); -1: the DBC's ID (shipped DBC: 0x100-0x103, 0x200)
        strokes: -1
        piston_pressures: -1
        rod_pressures: -1
        status: -1
        command: -1
      # E2E (AUTOSAR profile 1 style): each frame's CRC-8 also covers its 16-bit data ID, so a frame
      # cannot pass for another; your PLC must use the same IDs.
      data_ids: {strokes: 6657, piston_pressures: 6658, rod_pressures: 6659, status: 6660, command: 10753}
      signals:
        boom_stroke: BoomStroke
        arm_stroke: ArmStroke
        bucket_stroke: BucketStroke
        boom_p_piston: BoomPistonPressure
        arm_p_piston: ArmPistonPressure
        bucket_p_piston: BucketPistonPressure
        boom_p_rod: BoomRodPressure
        arm_p_rod: ArmRodPressure
        bucket_p_rod: BucketRodPressure
        mode: Mode
        fault_watchdog: FaultWatchdog
        fault_command: FaultCommand
        fault_sensor: FaultSensor
        fault_estop: FaultEstop
        watchdog_state: WatchdogState
        valves_enabled: ValvesEnabled
        command_age: CommandAge
        boom_current: BoomCurrent
        arm_current: ArmCurrent
        bucket_current: BucketCurrent
        enable: Enable
        heartbeat: Heartbeat
        reset: Reset
        strokes_counter: Counter
        strokes_crc: Crc
        piston_pressures_counter: Counter
        piston_pressures_crc: Crc
        rod_pressures_counter: Counter
        rod_pressures_crc: Crc
        status_counter: Counter
        status_crc: Crc
        command_counter: Counter
        command_crc: Crc

    # The simulated machine behind the simulated PLC (plc_sim, or sil_bus in the bridge's process).
    simulation:
      scenario_file: ""                 # empty: the installed config/scenarios/nominal.yaml
      trajectory_file: ""               # start pose = its first sample; empty: the installed typical excavation
      start_at_trajectory: true         # false: the scenario's initial strokes
      watchdog_timeout_s: 0.05          # no valid command for this long -> valves zero, FaultWatchdog
      heartbeat_timeout_s: 0.03         # enabled, no new command (Heartbeat toggle) this long -> zero, latched
      excitation_joint: ""              # boom|arm|bucket: start at that joint's identification pose (identify.launch.py)

controller:
  ros__parameters:
    controller_type: anmpc              # anmpc | lmpc
    estimate_timeout_s: 0.05            # older estimates -> zero valve current
    # MPC, paper eq. (21)/(27) and Table 4. Weights act on normalized quantities:
    # q on (stroke error / stroke range)^2, w on (delta u / delta u max)^2.
    mpc:
      prediction_horizon: 10
      control_horizon: 2
      # Exact penalty on the soft state constraints (per unit of normalized violation).
      soft_constraint_weight: 100.0
      # ... plus a quadratic one, so large violations cost more than any tracking gain.
      soft_constraint_quadratic_weight: 100.0
      osqp_max_iter: 2000
      osqp_eps_abs: 1.0e-5
      osqp_eps_rel: 1.0e-5
      # Predict through the command still on its way to the valves (model.actuation_delay_samples)?
      # Measured on the simulated machine it helps the tip (max 6.9 vs 8.2 mm) but overshoots the
      # friction-bound bucket at stick-slip reversals (max 1.9 vs 1.1 mm): off by default.
      predict_actuation_delay: false
      boom:   {q: 100.0, w: 0.01}
      arm:    {q: 100.0, w: 0.01}
      bucket: {q: 100.0, w: 0.01}
      # LMPC linearization point (x0 = [stroke m, velocity m/s, load pressure Pa], u0 mA), eq. (28).
      lmpc:
        # The paper's LMPC baseline has no disturbance model (the EKF estimate is ANMPC's extension).
        use_disturbance: false
        boom:   {x0: [0.19, 0.0, 0.0], u0_ma: 0.0}
        arm:    {x0: [0.2225, 0.0, 0.0], u0_ma: 0.0}
        bucket: {x0: [0.176, 0.0, 0.0], u0_ma: 0.0}
    # Path-following (excavator_control.control.governor): the reference is indexed by a path time that
    # advances at a rate in [0, 1] of real time; the rate falls when a cylinder runs out of headroom
    # (each signal ramps the rate target from 1 at *_start down to 0 at *_stop) and recovers when it
    # has it back. false: the time-indexed reference of the paper.
    governor:
      enabled: true
      load_pressure_start: 0.97         # |P_L| / load_pressure_max (the binding limit here, eq. (9))
      load_pressure_stop: 1.0
      input_start: 0.9                  # |u| / input_max (model input past the dead zone)
      input_stop: 1.0
      error_start_m: 2.0e-3             # |stroke - reference|
      error_stop_m: 6.0e-3
      rate_down_per_s: 2.0              # the rate falls from 1 to 0 in >= 0.5 s ...
      rate_up_per_s: 0.5                # ... and recovers in >= 2 s

estimator:
  ros__parameters:
    measurement_timeout_s: 0.05
    # EKF, paper eq. (22): standard deviations in SI units, per sample.
    ekf:
      gate_probability: 0.999          # Mahalanobis gate on the 2-dof innovation
      disturbance_enabled: true
      boom:   {process_std: [5.0e-5, 1.0e-2, 5.0e+5], measurement_std: [1.0e-4, 5.0e+4], disturbance_std_pa: 2.0e+5}
      arm:    {process_std: [5.0e-5, 1.0e-2, 5.0e+5], measurement_std: [1.0e-4, 5.0e+4], disturbance_std_pa: 2.0e+5}
      bucket: {process_std: [5.0e-5, 1.0e-2, 5.0e+5], measurement_std: [1.0e-4, 5.0e+4], disturbance_std_pa: 2.0e+5}

planner:
  ros__parameters:
    trajectory_file: ""                 # empty: the installed config/trajectories/typical_excavation.yaml
    autostart: true                     # start once measurements, estimates and commands flow
    start_delay_s: 1.0                  # the trajectory starts this long after ~/start

can_bridge:
  ros__parameters:
    interface: socketcan                # python-can interface (tests use "virtual")
    channel: can0
    bitrate: 500000                     # socketcan ignores it: set it with `ip link`
    # Safety stops (README, "Fail-safe behaviour"): each latches until `ros2 service call
    # /can_bridge/enable std_srvs/srv/Trigger`. Budgets: a lost command zeroes the valves within 30 ms
    # (first line: the PLC's heartbeat check, two scans without a new command), any other detected
    # fault within 50 ms (`excavator-faults` measures every row).
    command_timeout_s: 0.03             # newest command computed from a sample older than this -> stop
    sensor_timeout_s: 0.035             # no plausible PLC sample for this long -> stop (two lost cycles are
                                        # ridden through on the EKF's prediction; three are not)
    error_max_frames: 5                 # more bad sensor frames (DLC, CRC, range) than this ...
    error_window_s: 0.5                 # ... within this window: the link is sick
    reopen_backoff_min_s: 0.1           # failed bus: reopen after 0.1 s, doubling up to the max
    reopen_backoff_max_s: 5.0
    log_file: ""                        # raw log of all traffic: *.log (candump) or *.blf; empty: off
    # Real-time hygiene of the control process (README, "The machine's PC"): the receive thread runs
    # the one-process control cycle.
    realtime_priority: 0                # SCHED_FIFO priority, e.g. 80; 0: off
    cpu_affinity: ""                    # e.g. "1" (with isolcpus=1); empty: every CPU
    # Observers only (README, "Topics"): the six raw chamber pressures at 10 Hz; 1 = every PLC cycle.
    # Each 100 Hz topic costs ~60 us of the control process's interpreter time per cycle.
    chamber_pressures_every: 10

plc_sim:
  ros__parameters:
    # The simulated PLC on a real (v)CAN bus; what it simulates is "/**" simulation.
    interface: socketcan
    channel: vcan0
    bitrate: 500000

excite:
  ros__parameters:
    # The identification experiment (identify.launch.py, docs/README_identification.md): a signal on one
    # joint over a slow stroke-holding loop, the others holding; never together with the controller.
    joint: boom                         # boom | arm | bucket
    signal: prbs                        # prbs | multisine (eq. 11) | ramp (dead zone) | steps
    duration_s: 0.0                     # 0: prbs 60 s, multisine 30 s, steps 32 s, ramp from its rate
    amplitude_ma: 0.0                   # 0: 200 mA, less where the configured model would leave Table 4
    clock_period_s: 0.05                # PRBS bit
    order: 0                            # PRBS register bits; 0: the smallest covering the duration
    seed: 0
    multisine_scale: 0.0                # 0: amplitude / 200 mA
    ramp_rate_ma_s: 0.0                 # 0: from duration_s, else 20 mA/s
    operating_stroke_m: -1.0            # < 0: hold the moving joint where it stands at the start
    hold_bandwidth_rad_s: 3.0
    hold_integral_time_s: 0.0
    guard_band_fraction: 0.1            # stop 10 % of a stroke range before its limit ...
    pressure_guard_fraction: 0.95       # ... or at 95 % of |P_L| max
    measurement_timeout_s: 0.05
    ramp_motion_m: 0.005
    start_delay_s: 1.0                  # the signal starts 1 s after the bridge passes commands
    tail_s: 0.5                         # zero-current tail recorded after the run
    exit_when_done: false               # identify.launch.py sets it: the launch ends with the run

view:
  ros__parameters:
    # The view node (README_view): /joint_states, the tip topics and the measured tip trail for RViz and
    # Foxglove; never on the control path. A Path is re-sent whole: 20 s at 10 points/s is 200 poses
    # (16 kB) ten times a second.
    trail_window_s: 20.0
    trail_period_s: 0.1
