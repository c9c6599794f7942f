# hasel-shoulder rig configuration: the paper's rig on NI-DAQmx (issue 12; docs/HARDWARE.md).
# Two NI myDAQ (2 AI + 2 AO each, 200 kS/s, 8 DIO), four HV amplifiers, an external 2 kHz
# generator (GW-INSTEK SGF-1013) that the DAQ does not sample. Edit the device and line names
# (the placeholders are NI MAX's default names, myDAQ1 and myDAQ2) to match your rig; a name that
# does not exist is a start-up error naming its key.
#
# Wiring (docs/HARDWARE.md has the table and the bring-up checklist):
#   myDAQ1 ai0 <- H_phi1 sensing circuit (INA821 + 2 kHz band-pass out)
#   myDAQ1 ai1 <- H_phi2 sensing circuit
#   myDAQ2 ai0 <- H_theta1 sensing circuit
#   myDAQ2 ai1 <- H_theta2 sensing circuit
#   myDAQ1 ao0 -> Trek 20/20C input        (H_phi1, 2000 V/V)
#   myDAQ1 ao1 -> Trek 610E input          (H_phi2, 1000 V/V)
#   myDAQ2 ao0 -> PolyK PK-HVA10005 input  (H_theta1, 1000 V/V)
#   myDAQ2 ao1 -> PolyK PK-HVA10005 input  (H_theta2, 1000 V/V)
#   myDAQ1 DIO0 <- interlock loop (door switch + external e-stop, normally closed; high = closed)
#   myDAQ1 DIO1 -> HV enable (the amplifiers' remote enable / interlock inputs; high = enabled)
# The paper names H_phi1's amplifier only; which of the others has the Trek 610E is our
# assumption (the simulated rig's): check yours and swap the amplifier blocks if it differs.
backend: daqmx
rig:
  l_m_mm: 100
  control_rate_Hz: 200     # must equal daqmx.loop_rate_Hz: one 1000-sample block per tick
  sensing:
    # Nothing samples the SGF-1013: the lock-in tracks its carrier, and its frequency's drift moves
    # |V_H| through eq. 1 (0.44 % for 0.5 %), which the estimator would read as pose. Referred to
    # the nominal frequency it does not (docs/EXPERIMENTS.md; PERFORMANCE.md: 0.443 -> 0.386 mm).
    refer_to_nominal_frequency: true
    circuit_gain: 1          # the INA821's gain (G = 1 keeps V_H inside the myDAQ's +-10 V)
safety:
  discharge_rate_kV_per_s: 20
  channels:                # the supervisor's limits; daqmx.channels.* below must agree
    phi1:   {limit_kV: 5.5, slew_kV_per_s: 100}
    phi2:   {limit_kV: 5.5, slew_kV_per_s: 100}
    theta1: {limit_kV: 5.5, slew_kV_per_s: 100}
    theta2: {limit_kV: 5.5, slew_kV_per_s: 100}
mocap:                     # the lab's Qualisys QTM (docs/MOCAP.md): Calibrate and mocap feedback need it
  source: qtm
  qtm:
    host: qtm.lab            # placeholder: the QTM PC's address
    base_port: 22222         # QTM's default RT base port
    body: shoulder           # placeholder: the 6DOF body on the arm's tip, as named in QTM
    rate_Hz: 150             # [P] Qualisys at 150 Hz
    transport: tcp
    # QTM's frame -> the rig's. Placeholder (identity): measure it on the rig at rest with
    #   build/bin/qtm-probe --host qtm.lab --port 22222 --rest-pose --l-m-mm 100
    # and paste the R_RM and p_RM_mm it prints (docs/HARDWARE.md, bring-up step 4).
    R_RM: [[1, 0, 0], [0, 1, 0], [0, 0, 1]]
    p_RM_mm: [0, 0, 0]
daqmx:
  library: libnidaqmx.so.1     # NI-DAQmx's C library; tests point this at build/lib/libfake_nidaqmx.so
  sample_rate_Hz: 200000       # [P] myDAQ at 200 kS/s, hardware timed: the loop runs on this clock
  loop_rate_Hz: 200            # one block of sample_rate / loop_rate samples per tick
  ai_range_V: 10               # myDAQ AI: +-10 V (the INA821 keeps V_H inside it)
  read_margin_s: 0.010         # a block not there one period + this after the last: read timeout
  input_buffer_s: 1.0          # the driver's AI buffer: a loop this far behind overflows
  slip_skew_samples: 2         # the myDAQs' clocks drift apart: past this skew, slip one sample
  max_skew_samples: 200        # beyond this (1 ms) it is no drift but a stall or a lost block: daq_error
  excitation:                  # nominal: nothing samples the generator ([P] Fig. 2B)
    frequency_Hz: 2000
    amplitude_V: 10            # 10 Vpp x 2 (OP07CD) -> 10 V peak
  interlock: {line: myDAQ1/port0/line0, closed_level: high}
  hv_enable: {line: myDAQ1/port0/line1, on_level: high}
  channels:
    phi1:
      ai: myDAQ1/ai0
      ao: myDAQ1/ao0
      amplifier: {model: Trek 20/20C, gain_V_per_V: 2000, output_ceiling_kV: 20, slew_kV_per_s: 300}
      ao_range_V: 10         # phi1: 5.5 kV needs 2.75 V
      limit_kV: 5.5
      slew_kV_per_s: 100
    phi2:
      ai: myDAQ1/ai1
      ao: myDAQ1/ao1
      amplifier: {model: Trek 610E, gain_V_per_V: 1000, output_ceiling_kV: 10, slew_kV_per_s: 300}
      ao_range_V: 10         # phi2: 5.5 kV needs 5.5 V
      limit_kV: 5.5
      slew_kV_per_s: 100
    theta1:
      ai: myDAQ2/ai0
      ao: myDAQ2/ao0
      amplifier: {model: PolyK PK-HVA10005, gain_V_per_V: 1000, output_ceiling_kV: 10, slew_kV_per_s: 300}   # theta1
      ao_range_V: 10
      limit_kV: 5.5
      slew_kV_per_s: 100
    theta2:
      ai: myDAQ2/ai1
      ao: myDAQ2/ao1
      amplifier: {model: PolyK PK-HVA10005, gain_V_per_V: 1000, output_ceiling_kV: 10, slew_kV_per_s: 300}   # theta2
      ao_range_V: 10
      limit_kV: 5.5
      slew_kV_per_s: 100
