# Servos of PROCaN (PROCAN.md §3) and how pulse widths map to joint angles.
# Used by the servo_driver (angles -> pulses) and the world's servo plant (pulses -> motion).
types:
  # stall torque (N·m) and no-load speed (rad/s) from the study's Table 5; currents from the
  # vendors' data sheets at 6 V (MG996R: 10 mA idle, 170 mA no-load running, 1.4 A stall @4.8 V /
  # 2.5 A @6 V; MG90S: 10 mA idle, ~120 mA no-load, 0.7 A stall; TD-8135MG (35 kg·cm class):
  # ~10 mA idle, ~200 mA no-load, 3.0 A stall).
  TD-8135MG: {stall_torque_nm: 3.43, no_load_speed_rad_s: 4.76, mass_kg: 0.075,
              idle_current_a: 0.010, no_load_current_a: 0.200, stall_current_a: 3.0}
  MG996R:    {stall_torque_nm: 1.088, no_load_speed_rad_s: 7.47, mass_kg: 0.055,
              idle_current_a: 0.010, no_load_current_a: 0.170, stall_current_a: 2.5}
  MG90S:     {stall_torque_nm: 0.216, no_load_speed_rad_s: 13.08, mass_kg: 0.014,
              idle_current_a: 0.010, no_load_current_a: 0.120, stall_current_a: 0.7}
# One PWM channel per servo, in /servo/pulse_us order. J1 and J2 are two servos geared together.
channels:
  - {joint: j1, type: TD-8135MG}
  - {joint: j1, type: MG996R}
  - {joint: j2, type: TD-8135MG}
  - {joint: j2, type: MG996R}
  - {joint: j3, type: TD-8135MG}
  - {joint: j4, type: TD-8135MG}
  - {joint: j5, type: MG90S}
  - {joint: j6, type: MG90S}
# Calibration (every channel): the joint range -pi..+pi spans 500..2500 us, 1500 us = 0 rad
# (a 360-degree servo mapping; the study's joints need the full +-pi).
calibration:
  center_us: 1500.0
  us_per_rad: 318.30988618379067    # 1000 us / pi
  min_us: 500.0
  max_us: 2500.0
# PCA9685-style output: 12-bit counter at 50 Hz -> 20000 us / 4096 = 4.8828 us per count.
pwm:
  frequency_hz: 50.0
  bits: 12
# Position-servo plant (world): speed command = gain * angle error, saturated at the no-load
# speed; torque available falls linearly from stall at 0 speed to 0 at no-load speed (DC motor).
plant:
  proportional_band_rad: 0.17     # error at which a servo runs at full speed (~10 degrees)
  deadband_us: 2.0                # hobby-servo dead band on the pulse width
# Power: 2S4P pack of the 8 18650 cells (7.4 V nominal, 4 x 3.0 Ah), servo rail at 6.0 V through
# a regulator; per servo I = idle + no_load * |w|/w_noload + (stall - idle) * |tau|/tau_stall.
power:
  servo_rail_v: 6.0
  battery_nominal_v: 7.4
  battery_capacity_ah: 12.0
  regulator_efficiency: 0.90
  computer_power_w: 3.0           # Raspberry Pi 3B + camera, from the pack
