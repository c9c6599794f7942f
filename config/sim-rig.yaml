# hasel-shoulder rig configuration: the simulated rig (the default backend).
# Every key is optional; unknown keys are errors. Units are in the key names.
rig:
  l_m_mm: 100              # manipulator length; the paper does not give it (rig-facts.md)
  control_rate_Hz: 200     # [P] control loop at 200 Hz: one 1000-sample DAQ block per tick
  tendon_map:              # the controller's map T ([P] "Mapping task space to tendon space")
    q_t_mm: 3.75
    r_t_mm: 5.0
safety:
  discharge_rate_kV_per_s: 20   # Stopping and HV faults ramp down at this rate
  channels:                     # limits may only be lowered below the compiled-in 5.5 kV
    phi1:   {limit_kV: 5.5, slew_kV_per_s: 100}
    phi2:   {limit_kV: 5.5, slew_kV_per_s: 100}
    theta1: {limit_kV: 5.5, slew_kV_per_s: 100}
    theta2: {limit_kV: 5.5, slew_kV_per_s: 100}
controller:
  ff_pi:                        # ours: inverse-model feedforward + PI in tendon space
    kp_kV_per_mm: 1.0
    ki_kV_per_mm_s: 4.0
    lookahead_s: 0.04
  paper:
    self_sensing_control_lowpass_tau_s: 0.01   # [P] a control low-pass for self-sensing; value ours
sim:
  seed: 1
