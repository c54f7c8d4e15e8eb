# Study experiment 4 (PROCAN.md §7). CubeSat centre relative to the base centroid at t = 0.
name: exp4
target:
  position_m: [0.367, -0.248, 0.423]          # in base_link (= world at t = 0)
  rpy_deg: [0, 0, 45]
  linear_velocity_m_s: [0.0, 0.0, 0.0]
  angular_velocity_rad_s: [0.0, 0.0, 0.0]
base_mass: heavy              # preset (light/heavy) or kg
initial_joints: [0.0, 2.6, 2.6, 1.5708, 0.0, 0.0]   # rad; the `stowed` pose
time_limit_s: 120.0
sensors: {}                        # overrides of config/world.yaml sensor noise (see scenario.py)
study:
  outcome: "failed: collisions, then out of reach (closest 17.42 cm)"
  captured: false
  time_s: 141.9
  # per-experiment means and maxima of the most varying quantity (PROCAN.md §7)
  torque_mean_nm: 0.008
  torque_max_nm: 0.027
  torque_joint: j1
  base_displacement_mean_m: 0.043
  base_displacement_max_m: 0.0512
  base_displacement_axis: z
  attitude_mean_rad: 0.437
  attitude_max_rad: 0.784
  attitude_axis: alpha
  consumption_mah: 765
