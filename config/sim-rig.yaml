# hasel-shoulder rig configuration: the simulated rig (the default backend).
# Every key is optional; unknown keys are errors. Units are in the key names.
rig:
  l_m_mm: 100              # manipulator length; the paper does not give it (rig-facts.md)
  control_rate_Hz: 200     # [P] control loop at 200 Hz: one 1000-sample DAQ block per tick
  tendon_map:              # the controller's map T ([P] "Mapping task space to tendon space")
    q_t_mm: 3.75
    r_t_mm: 5.0
  sensing:                 # the lock-in front end (docs/EXPERIMENTS.md, "The excitation generator")
    refer_to_nominal_frequency: false   # true: amplitudes referred to the nominal carrier through
                                        #   eq. 1 (a drifting generator then reads as no motion)
    circuit_gain: 1        # V_AC at the DAQ per volt of excitation: the INA821 at G = 1 [A]
safety:
  discharge_rate_kV_per_s: 20   # Stopping and HV faults ramp down at this rate
  channels:                     # limits may only be lowered below the compiled-in 5.5 kV
    phi1:   {limit_kV: 5.5, slew_kV_per_s: 100}
    phi2:   {limit_kV: 5.5, slew_kV_per_s: 100}
    theta1: {limit_kV: 5.5, slew_kV_per_s: 100}
    theta2: {limit_kV: 5.5, slew_kV_per_s: 100}
  timing_profile: standard      # standard (stock kernel) | strict (PREEMPT_RT host): the late-tick
                                #   budget and the watchdog's freeze bound (docs/SAFETY.md). standard:
                                #   10 late ticks in a row or 40 in 1 s fault, 50 ms freeze bound;
                                #   strict: 3, 10 and 20 ms. Keys below override the profile's:
  thresholds:                   # docs/SAFETY.md: every check, its response and its test
    # deadline_misses_to_fault, deadline_window_s, deadline_misses_in_window, watchdog_stale_s
    daq_failures_to_fault: 2        # read errors or timeouts in a row (one: hold the last request)
    daq_stale_ticks: 2              # the sample counter may stand still this many ticks
    sensing_open_fraction: 0.95     # V_H above this fraction of V_AC (rms): open circuit
    sensing_rail_V: 9.5
    sensing_short_V: 0.3            # below: short (all channels: excitation lost)
    sensing_persist_ticks: 4
    sensing_model_tolerance_V: 1.5  # sensing vs the command's expectation: breakdown / torn pouch
    sensing_model_persist_s: 0.2
    sensing_model_min_kV: 1.0
    mocap_lost_s: 0.100             # no valid frame this long with mocap feedback
    estimator_range_persist_s: 0.5
    tracking_error_mm: 40.0         # a runaway, not a slow controller
    tracking_persist_s: 2.0
    oscillation_window_s: 1.0       # limit cycles, which reset the check above every swing:
    oscillation_swing_mm: 15.0      #   the tracking error's standard deviation over the window
    saturation_fraction: 0.95       #   a channel at >= 0.95 x its limit is "at the limit" ...
    saturation_window_s: 1.0        #   ... and antagonists trading places there
    saturation_alternations: 3      #   this many times within the window
    arming_ticks: 10                # consecutive clean self-test ticks before Armed
controller:
  ff_pi:                        # ours: inverse-model feedforward + PI in tendon space
    kp_kV_per_mm: 1.0           # [0, 2]: larger gains never held a run on the 20 plausible rigs (docs/EXPERIMENTS.md, "Gain limits")
    ki_kV_per_mm_s: 7.0         # [0, 20]; 7 is the largest that holds every plausible range on 60 rigs (docs/EXPERIMENTS.md, "Sweeps")
    lookahead_s: 0.04
    kd_kV_s_per_mm: 0.02        # derivative on the error's rate, [0, 0.15]: holds all 20 seeds and the plausible ranges (docs/EXPERIMENTS.md, "Sweeps")
    derivative_tau_s: 0.02      # the rate's low-pass, [0, 1] s
    engage_s: 0.5               # after arming or a new controller the feedback fades in over this, [0, 5] s: slack tendons fool self-sensing
  paper:
    self_sensing_control_lowpass_tau_s: 0.01   # [P] a control low-pass for self-sensing; value ours
service:
  deadman_s: 0.5                # lease heartbeat timeout: the rig ramps down when it is missed (docs/SAFETY.md: why 0.5 s)
  recording_flush_s: 0.05       # how often state.csv is written and flushed: what a kill -9 can lose
  motion_limits:                # every RunTrajectory is checked against these before anything moves
    max_speed_mm_per_s: 100     # tip speed; ~5x the lemniscate's peak
    max_accel_mm_per_s2: 1000   # tip acceleration, averaged over accel_window_s
    accel_window_s: 0.1         # a polyline corner (the star) is a velocity step; HASELs lag ~10 ms
    max_points: 100000          # waypoints per request
    sphere_tolerance_mm: 1.0    # task-space waypoints off the sphere of radius l_m by more: rejected
    max_duration_s: 3600        # a whole request, repeats included; a teleop session too
  teleop:                       # the live-setpoint stream (docs/SERVICE.md, "Teleoperation")
    hold_after_s: 0.25          # no setpoint for this long (rig time): the arm stops and holds, [0.02, 10]
    max_jerk_mm_per_s3: 50000   # the setpoint filter's jerk; speed and acceleration are motion_limits', [100, 1e7]
calibration:
  cone_deg: 45                  # how far from rest the calibration path goes (boot and Calibrate); a self-sensing run beyond the estimator's covered cone (+1 deg) is refused (docs/EXPERIMENTS.md)
sim:
  seed: 1
