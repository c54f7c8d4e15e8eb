# Parameters of the graph's nodes used by `procan run` (merged in this order: these defaults, the
# scenario, then `--set NODE.PARAM=VALUE`). The world's own settings are config/world.yaml.
servo_driver:
  watchdog_timeout_s: 0.2     # hold the arm after this long without a valid command (s, sim)
  command_period_s: 0.02      # nominal command period (s)
  joint_margin_rad: 0.02      # targets stay this far inside the joint limits
  battery_rate_hz: 10.0
recorder:
  discovery_period_s: 0.5
scripted_motion:
  duration_s: 6.0             # the sine sweep (s, sim), then zero rates
  hold_s: 1.0                 # before DONE
  amplitude: 0.8              # fraction of omega
