# The excavator arm: geometry and rigid-body parameters. ONE source of truth for the URDF
# (urdf/excavator_arm.urdf is generated from this file: `python -m excavator_control.core.arm`)
# and for the rigid-body terms used by the simulator, the controller and the cacher.
#
# Frame: origin at the boom-foot pin, x forward, y up, gravity along -y.
# Joints: boom angle absolute from +x; arm (stick) angle relative to the boom; bucket angle
# relative to the arm; tip orientation theta = sum of the three.
# Sources (see shared reference/machine_parameters.md):
#   S1 = xuexianlim/eXactMPC (geometry x0.75, masses scaled to the paper's 110 kg arm),
#   "paper" = Maeda, Singh, Rye; "est" = estimated.
arm:
  joint_names: [boom, arm, bucket]
  link_length_m: [1.5375, 0.7875, 0.4252]          # S1 x0.75: boom->arm pin, arm->bucket pin, bucket pin->tip
  link_mass_kg: [60.9, 34.9, 14.2]                 # S1 scaled to 110 kg total (paper)
  link_com_m: [[0.769, 0.288], [0.169, 0.170], [0.217, 0.125]]   # S1 x0.75, in each link's frame
  link_inertia_com_kgm2: [10.22, 4.56, 0.455]      # S1, I ~ m L^2 scaling
  joint_lower_deg: [-27.1, -148.1, -164.2]         # S1 (unscaled angles)
  joint_upper_deg: [62.6, -29.2, 44.9]             # S1
  # Flow-limited joint speed at full spool and no load: rated 50 L/min (est; see plant.yaml)
  # over the cap-side area and the mean moment arm of each cylinder:
  # boom: 8.33e-4 m^3/s / 2.83e-3 m^2 / 0.21 m = 1.4 rad/s; arm: /2.38e-3/0.19 = 1.85;
  # bucket: /1.96e-3/0.09 = 4.7. Trajectories are validated against these.
  joint_velocity_limit_rad_s: [1.4, 1.85, 4.7]
  # Supply pressure 180 bar (paper) x cap-side area x moment arm (est, 1.5 t class):
  # boom 60 mm bore: 50.9 kN x 0.21 m; arm 55 mm: 42.8 kN x 0.19 m; bucket 50 mm: 35.3 kN x 0.09 m.
  joint_effort_limit_nm: [10690.0, 8130.0, 3180.0]
  gravity_m_s2: 9.81
  mass_scale: 1.0                                  # T6 sensitivity: 1.5
