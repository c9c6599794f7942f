# hasel-shoulder rig configuration: the simulated rig with its motion capture over the Qualisys RT
# protocol (docs/MOCAP.md). shoulderd serves the simulated rig's cameras as a QTM on 127.0.0.1 (the
# in-process qtm-sim) and reads them back with the same client a real QTM gets: mocap feedback then
# crosses real TCP and the real packet layer. Everything else is sim-rig.yaml.
extends: sim-rig.yaml
mocap:
  source: qtm                # sim: the simulated rig's cameras in process; qtm: a QTM RT server
  simulated_qtm:
    enabled: true
    # Where the rig hangs in the simulated lab (QTM's frame, z up): 1.2 m up, turned 90 deg about z.
    # Ours: a QTM's frame is never the rig's, so the transform below has real work to do.
    R_MR: [[0, -1, 0], [1, 0, 0], [0, 0, 1]]
    p_MR_mm: [400, -250, 1200]
  qtm:
    host: 127.0.0.1
    base_port: 0             # 0: the simulated QTM picks free ports (a real QTM: 22222)
    body: shoulder           # the 6DOF body's name in the QTM project
    rate_Hz: 150             # [P] Qualisys at 150 Hz: every camera frame
    transport: tcp           # tcp | udp
    # QTM's frame -> the rig's: the inverse of the pose above (build/bin/qtm-probe --rest-pose
    # measures it on a real rig).
    R_RM: [[0, 1, 0], [-1, 0, 0], [0, 0, 1]]
    p_RM_mm: [250, 400, -1200]
