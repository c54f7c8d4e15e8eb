# Study experiment 3 (PROCAN.md §7). CubeSat centre relative to the base centroid at t = 0.
name: exp3
target:
  position_m: [-0.1, 0.0, 0.4]          # in base_link (= world at t = 0)
  rpy_deg: [0, 0, 0]
  linear_velocity_m_s: [0.0, 0.0, 0.0]
  angular_velocity_rad_s: [0.0, 0.0, 0.0]
base_mass: heavy              # preset (light/heavy) or kg
initial_joints: [3.14, 2.6, 2.6, 1.5708, 0.0, 0.0]   # rad; the `stowed` pose, J1 turned to 3.14 rad
time_limit_s: 120.0
sensors: {}                        # overrides of config/world.yaml sensor noise (see scenario.py)
study:
  outcome: "captured (J1 starts at 3.14 rad)"
  captured: true
  time_s: 53.9
  # per-experiment means and maxima of the most varying quantity (PROCAN.md §7)
  torque_mean_nm: 0.005
  torque_max_nm: 0.068
  torque_joint: j2
  base_displacement_mean_m: 0.045
  base_displacement_max_m: 0.0477
  base_displacement_axis: z
  attitude_mean_rad: 0.303
  attitude_max_rad: 0.308
  attitude_axis: gamma
  # the study's text (§5.3, Figure 42): "a variação de β foi de 0.525 rad, inferior à do
  # experimento 2.1" (0.535). The table's "most varying quantity" is γ (mean 0.303, max
  # 0.308, nearly constant; likely the turn of J1 to its 3.14 rad start, which alone yaws our
  # heavy base 0.335 rad γ at the stowed fold); β, the axis the arm's reach pitches, varied
  # more. Shown beside the tabled figure, not in its place.
  attitude_text_rad: 0.525
  attitude_text_axis: beta
  consumption_mah: 291
