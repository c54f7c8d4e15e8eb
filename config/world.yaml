# Defaults of the PyBullet world (a scenario's `sensors:` section overrides sensor values).
physics:
  time_step_s: 0.001              # 1 kHz (the study used 0.005)
  control_period_s: 0.02          # world publishes joint states / odom and consumes pulses at 50 Hz
  real_time_factor: 1.0           # 0 = as fast as possible
  lockstep: false                 # advance a control period only after its servo pulses arrived
  # wall time to wait for a period's pulses (or perception) before stepping anyway: longer than
  # the controller's longest plan (3-5 s on an idle core, a failing search ~10 s, more under
  # load), so that a lock-step run waits for its plans, as it should (at 5 s the world stepped on
  # with held pulses during exp1, exp2, exp4, exp5 and exp5_1's plans)
  lockstep_timeout_s: 30.0
  lockstep_perception: false      # lock-step also waits, after each camera frame, until range_fusion has processed it
camera:
  rate_hz: 15.0
  width: 853
  height: 480
  fov_diagonal_deg: 90.0          # C930e: 90 degrees treated as diagonal FOV
  near_m: 0.01
  far_m: 5.0
  pixel_noise_std: 2.0            # additive Gaussian noise, 8-bit levels
  frame_drop_prob: 0.0
laser:
  rate_hz: 25.0
  min_range_m: 0.02
  max_range_m: 2.0
  noise_std_m: 0.002
  dropout_prob: 0.02              # a dropout publishes NaN (REP-117: erroneous reading)
joint_noise_std_rad: 0.0
capture:
  tolerance_m: 0.03               # closing the tool locks the CubeSat when its centre is this close to the TCP
seed: 1
