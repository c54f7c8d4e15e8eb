# PROCaN robot description: the numbers urdf/procan.urdf is generated from
# (`procan urdf --out urdf/procan.urdf`; a test keeps the two identical).
# Units: SI (m, kg, rad, N·m, rad/s). Sources: ../shared/spec/PROCAN.md §1-§3.

# Modified (Craig) DH rows: T = RotX(alpha_prev) TransX(a_prev) TransZ(d) RotZ(theta).
# Row k places frame k in frame k-1 (row 1 places link1/J1 in base_link).
# The last row (J6 -> end effector) is the fixed `tool` frame on link6.
dh:
  - {name: j1, d: 0.0,     a_prev: 0.1160,  alpha_prev_deg: 0.0}
  - {name: j2, d: 0.0294,  a_prev: 0.0,     alpha_prev_deg: 90.0}
  - {name: j3, d: 0.0,     a_prev: 0.2300,  alpha_prev_deg: 180.0}
  - {name: j4, d: -0.0048, a_prev: 0.1721,  alpha_prev_deg: 90.0}
  - {name: j5, d: 0.0,     a_prev: 0.0205,  alpha_prev_deg: -90.0}
  - {name: j6, d: 0.0,     a_prev: -0.0019, alpha_prev_deg: 90.0}
  - {name: tool, d: 0.0,   a_prev: 0.0884,  alpha_prev_deg: 0.0}

# Joint limits (same for every joint): the study's joints reach 3.14 rad, so +-pi.
joint_limit_rad: 3.141592653589793
# Effort limits = servo stall torque (J1, J2: TD-8135MG + MG996R paired), N·m.
effort_limit_nm: [4.52, 4.52, 3.43, 3.43, 0.216, 0.216]
# Velocity limits = the study's omega, rad/s; omega40 applies with the 2 kg payload held.
velocity_limit_rad_s: [0.581, 0.581, 0.769, 0.769, 13.08, 13.08]
velocity_limit_payload_rad_s: [0.25, 0.25, 0.331, 0.331, 5.624, 5.624]

# Base: the satellite bus, a uniform solid box centred on base_link (its centroid).
base:
  size_m: [0.2, 0.2, 0.2]
  mass_presets_kg: {light: 1.874, heavy: 10.5}
  default_preset: heavy

# Links: masses from the study's Table 2. Each link is a thin-walled box of aluminium
# sheet (1.5 mm) spanning from its joint to the next one, `width_m` square cross-section;
# the mass is spread evenly over the shell's surface (see procan_ros/urdf_builder.py).
links:
  link1: {mass_kg: 0.330, width_m: 0.06}   # L1: J1 turntable with the paired J2 servos
  link2: {mass_kg: 0.201, width_m: 0.05}   # L2: 0.230 m upper arm
  link3: {mass_kg: 0.279, width_m: 0.05}   # L3: forearm
  link4: {mass_kg: 0.222, width_m: 0.05}   # L4: wrist bracket
  link5: {mass_kg: 0.099, width_m: 0.04}   # L5: wrist bracket
  link6: {mass_kg: 0.150, width_m: 0.04}   # end effector: tool flange + camera + laser

# Sensors and tool on link6 (frame of J6, tool axis = +x of link6, along the DH end row).
end_effector:
  camera_offset_m: 0.038       # camera 38 mm in front of the J6 axis, looking along +x
  camera_to_tcp_m: 0.128       # TCP 12.8 cm in front of the camera
  laser_offset_m: [0.038, 0.0, -0.015]   # laser 15 mm below the camera, beam along +x
  # Capture tool: a square cage of four net panels around the TCP, open at its mouth.
  # 0.15 m inside: the 0.1 m cube fits leant up to ~28° from a face normal (6 mm margin), so the
  # approach can come in near the line of sight (0.14 m: ~18°; exp2_1's base turned 0.18 rad
  # against 0.085 now). 0.16 m: the front sweep's cage hit exp5_1's cube (the harness).
  tool_cage:
    inner_width_m: 0.15
    bar_m: 0.008               # panel thickness
    depth_end_m: 0.23          # panels run from the tool flange to x = 0.23 m

# Named joint poses j1..j6, rad.
poses:
  zero: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
  stowed: [0.0, 2.6, 2.6, 1.5708, 0.0, 0.0]   # folded over the base, tool to +y, clear of the targets
  extended: [0.0, 0.7854, 0.0, 0.0, 0.0, 0.0]

# The study's target: a 1U CubeSat.
cubesat:
  edge_m: 0.1
  mass_kg: 2.0
