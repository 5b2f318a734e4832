# The controller's simple model (rigid body + actuator inertia + viscous friction), used for
# online compensation (mode "online", paper eq. 2) and by compensation_cacher. Matched to
# config/plant.yaml by default; friction_scale sets the mismatch of E1-E3.
model:
  machine_file: machine.yaml
  mass_scale: 1.0
  actuator_inertia_kgm2: [46.2, 4.0, 0.27]
  viscous_nm_s_rad: [7847.0, 680.0, 45.9]
  friction_scale: 1.0
  # A load in the bucket: point mass, kg, at (x, y) in the bucket link's frame, m (x from the
  # bucket pin towards the tip); added to the bucket link. Fitted by excavator_identify --payload.
  payload_mass_kg: 0.0
  payload_com_m: [0.0, 0.0]
  compliance:                               # springs in the cacher's forward simulation only
    enabled: true
    natural_frequency_hz: [2.5, 5.0, 5.0]
    damping_ratio: [0.25, 0.70, 0.25]
    reference_joint_deg: [16.3, -52.3, -84.0]
