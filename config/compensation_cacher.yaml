# compensation_cacher parameters:
#   compensation_cacher --ros-args --params-file config/compensation_cacher.yaml
# Keys = fields of excavator_control.core.cacher.CacherParams. The simulated controller
# (natural_frequency_hz ... elbow) is excavator_control.core.cacher.CacheSpec, the one
# definition shared with osc_controller (its cache_* keys + its elbow) and the main job; the
# defaults make the table osc_controller looks up for mode "cached".
# Complete file: every parameter must be set here (a missing, unknown, duplicate or malformed
# key stops the node naming this file and the key); -p name:=value overrides on top.
/**:
  ros__parameters:
    model_file: model.yaml          # the simple model (rigid body + viscous friction [+ springs])
    trajectories: [excavation, step_x]   # names under trajectory_dir, or paths; [] = all
    trajectory_dir: ""              # "" = the package's config/trajectories
    table_dir: tables               # the library of local compensations (relative to cwd)
    natural_frequency_hz: 3.0       # simulated controller: task-space PD f_n, Hz (Fig. 11: 3 or 12)
    damping_ratio: 0.7
    rate_hz: 500.0                  # simulated control rate = table rate, Hz (>= the live rate)
    settle_s: 1.0                   # simulated time after the trajectory's end, s
    step_s: 0.0005                  # model integration step, s
    compliant: true                 # false = the stiff model of Fig. 11's 12 Hz cache
    elbow: down
    friction_scale: 1.0             # x the model's friction_scale (E2/E3 mismatch caches)
    joint_speed_margin: 1.0
