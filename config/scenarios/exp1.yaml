# Study experiment 1 (PROCAN.md §7). CubeSat centre relative to the base centroid at t = 0.
name: exp1
target:
  position_m: [0.3, 0.0, 0.2]          # in base_link (= world at t = 0)
  rpy_deg: [0, 0, 0]
  linear_velocity_m_s: [0.0, 0.0, 0.0]
  angular_velocity_rad_s: [0.0, 0.0, 0.0]
base_mass: light              # preset (light/heavy) or kg
initial_joints: [0.0, 2.6, 2.6, 1.5708, 0.0, 0.0]   # rad; the `stowed` pose
time_limit_s: 120.0
sensors: {}                        # overrides of config/world.yaml sensor noise (see scenario.py)
study:
  outcome: "reached, TCP 11.03 cm short (J2 at its limit)"
  captured: false
  time_s: 55.3
  # per-experiment means and maxima of the most varying quantity (PROCAN.md §7)
  torque_mean_nm: 0.004
  torque_max_nm: 0.055
  torque_joint: j2
  base_displacement_mean_m: 0.071
  base_displacement_max_m: 0.0975
  base_displacement_axis: z
  attitude_mean_rad: 0.237
  attitude_max_rad: 1.202
  attitude_axis: beta
  consumption_mah: 298
