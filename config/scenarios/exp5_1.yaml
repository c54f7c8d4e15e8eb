# Study experiment 5.1 (PROCAN.md §7). CubeSat centre relative to the base centroid at t = 0.
name: exp5_1
target:
  position_m: [0.265, -0.149, 0.314]          # in base_link (= world at t = 0)
  rpy_deg: [0, 0, 0]
  linear_velocity_m_s: [0.0, 0.0, 0.0]
  angular_velocity_rad_s: [0.0, 0.0, 0.0]
base_mass: heavy              # preset (light/heavy) or kg
initial_joints: [0.0, 2.6, 2.6, 1.5708, 0.0, 0.0]   # rad; the `stowed` pose
time_limit_s: 120.0
sensors: {}                        # overrides of config/world.yaml sensor noise (see scenario.py)
study:
  outcome: "captured"
  captured: true
  time_s: 59.0
  # per-experiment means and maxima of the most varying quantity (PROCAN.md §7)
  torque_mean_nm: 0.011
  torque_max_nm: 0.036
  torque_joint: j1
  base_displacement_mean_m: 0.042
  base_displacement_max_m: 0.048
  base_displacement_axis: z
  attitude_mean_rad: 0.174
  attitude_max_rad: 0.551
  attitude_axis: alpha
  consumption_mah: 318
