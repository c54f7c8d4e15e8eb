# Capture controller (procan_ros/rmrc.py, procan_ros/capture_phases.py), loaded and checked by
# procan_ros/controller_config.py. Units SI, stated by each key's suffix. Frames: `world`
# (inertial = base pose at t = 0, from /base/odom) and `base_link` (target estimate).
# `common` holds every key; a preset overrides some of them (`./procan run --set ...` picks one).
control_period_s: 0.02            # one command per world period (50 Hz)
# A cycle's time going back further than this (a bag played in a loop, a world restarted under a
# running controller) starts the controller over in SCAN; a smaller step back repeats the last
# command without stepping (a state re-sent with an older stamp).
clock_back_restart_s: 1.0
default_preset: default

common:
  # Rate limiter on the command (never a jump): |Δθ̇| per period <= this × period.
  max_joint_acceleration_rad_s2: [3.0, 3.0, 4.0, 4.0, 40.0, 40.0]

  rmrc:
    # Weighted least-norm GJM inverse: minimise θ̇ᵀ(diag(w) + μ BᵀB)θ̇, B = base angular
    # velocity per joint rate (−H_b⁻¹H_bm rows 3..5), so the redundancy turns the base least.
    joint_weights: [1.0, 1.0, 1.0, 1.0, 0.3, 0.3]
    base_rotation_weight: 20.0      # μ (dimensionless); 0 = plain least norm
    # Damped least squares: λ² = λmax²(1 − (σmin/ε)²) for σmin < ε. σ is of the weighted
    # Jacobian J W^-½, which the base-rotation weight shrinks: on the light base two of its
    # linear σ lie at 0.02-0.04 all through exp1's servo leg, and at λmax 0.03 the realised TCP
    # velocity fell 35 % short of the command, the vertical with the wrong sign (the cube 8.6 mm
    # off the tool axis, a cage panel on it; the full 6-row task has no redundancy, so the
    # damping is all that the weight changes there). At 0.01 it is realised within a few mm/s;
    # the singularity slow-down and stop (κ 17 / 30) and the speed caps bound the rates.
    damping_max: 0.01
    sigma_threshold: 0.04
    # Condition number κ of the task Jacobian (angular rows × condition_length_m); MoveIt Servo's
    # 17 / 30: scale down between them, stop beyond, only when the command raises κ.
    condition_length_m: 0.1
    condition_slowdown: 17.0
    condition_stop: 30.0
    condition_probe_s: 0.05         # look-ahead (s of the command) to tell towards/away
    # Joint limits (±joint_limit_rad of robot.yaml): frozen within the stop margin when driven
    # outwards, outward rate capped linearly inside the slow zone.
    limit_stop_margin_rad: 0.06
    limit_slow_zone_rad: 0.3
    # of ω (ω40 with the payload); the servo driver's own limit is ω. The servos follow 15 mrad
    # PWM counts sent once a control period, so a 100 ms window holds 3 or 4 of them: at 0.95 the
    # 100 ms means of j1/j2 reached 1.029 ω (j3/j4 0.997), at 0.90 1.006 ω, at 0.88 0.93 ω (j3/j4
    # 0.98; test_servo.py, test_the_top_speed_fraction_keeps_100ms_means_within_omega).
    speed_fraction: 0.88

  ik:                               # the APPROACH plan: damped Gauss-Newton, fixed base
    iterations: 80
    damping: 0.02
    max_step_rad: 0.4
    position_tolerance_m: 0.001
    axis_tolerance_rad: 0.005
    axis_weight_m: 0.1              # tool-axis rows weighted as 0.1 m per rad
    limit_margin_rad: 0.08          # plan inside ±(limit − this)

  estimate:
    stale_after_s: 0.4              # no fresh estimate for this long: hold (zero rates)
    lost_after_s: 2.0               # ...for this long: track lost, back to SCAN (in SERVO from the
    #                                 arrival at the pre-capture pose if later: after a blind transit
    #                                 the view from there gets its chance first)
    max_position_std_m: 0.05        # an estimate with a larger σ (sqrt of the largest eigenvalue) is ignored
    position_filter_s: 0.1          # first-order smoothing of the fix (world); range fusion already filters
    velocity_filter_s: 0.3          # first-order filter of the target's velocity (world)
    # ... learnt only from consecutive fixes whose σ are both below this: a converging track is
    # not a moving target. exp5_1's first fixes (σ 12-14 mm) sat 1.6-2.3 cm short of the cube,
    # the next (σ 4.6 mm) on it; differenced, they made a 7 cm/s "drift", the fix was extrapolated
    # 2-3 cm while the camera looked away in the transit, and the approach was re-planned three
    # times (then touched the cube and aborted).
    # (A plan may be made from fixes up to approach.plan_max_std_m, 6 mm, whose velocity is not learnt.)
    velocity_max_std_m: 0.005
    # A stray estimate from an odd view (a box cut by the border mid-transit) can jump centimetres
    # with a σ of millimetres: further than jump_gate_sigma combined σ (and jump_min_m) from the
    # fix, it is held back until such estimates persist for jump_confirm_s.
    jump_gate_sigma: 4.0
    jump_min_m: 0.02
    jump_confirm_s: 0.5
    jump_growth_m_s: 0.01           # the fix's σ grows this fast between estimates (for at most max_extrapolation_s)
    # The cube's attitude from range fusion sets the face normals of the plan when its σ is below
    # this; otherwise the world axes. Under raised noise it came 8-9° off with σ 6-7°, and no
    # approach fitted the tilted cube (exp2_1 aborted at the first plan). 0.05 until 2026-12-22:
    # from the light base's rise exp1's estimate came 29-33° off with σ 0.035-0.038 (world seeds
    # 1-3; the laser's first hits on a cube 0.22 m away), so the plan took a tilted cube: no
    # feasible approach (seed 2) or a servo leg into the cube (seed 3, 10 contacts); exp5_1's
    # re-plan took one 9° off at σ 0.03-0.047. Every estimate measured below 0.03 was within 3°.
    # With range fusion's two clouds (clouds: 2, not the default) 0.05 was tried again: exp1
    # re-planned for a 2.8 cm shift at 14.4 s and aborted after 2 contacts (docs/experiments-log.md).
    orientation_max_std_rad: 0.03
    # Where the world axes give no feasible approach and the attitude is not below the gate above,
    # the plan is tried once more along the estimate's attitude if its σ is below this and it is
    # more than orientation_reject_sigma σ from the axes taken so far (the world
    # axes first: an attitude that passes this gate and not the one above may still be several
    # degrees off, and the cube axis-aligned). exp4's cube is yawed 45°: back at the stowed fold
    # range fusion's attitude stayed at σ 0.040-0.047 rad (world seed 5, 1.6-2.8° off) and
    # 0.055-0.058 (seed 6, 2.4-3.0° off), and with the world axes both aborted. In the table's
    # runs of world seeds 1-6, every estimate below σ 0.05 was within 5.4° of the truth, below
    # 0.07 within 10.4° (0.07-0.10: 13.7°).
    orientation_fallback_std_rad: 0.07
    # In SERVO and CAPTURE such a less certain attitude (σ below orientation_fallback_std_rad)
    # also replaces the cube's axes the plan was made with (the world axes, an older attitude)
    # where it is more than this many σ from them: the cage's roll follows it. exp2_1 with the
    # cube yawed 30° (not a study scenario) was planned on the world axes (σ 17° then); in SERVO
    # the attitude came 0.5-0.9° off at σ 2.4-3.1°, never below the gate above, the cage stayed
    # 30° off the faces, pushed the cube (7 contacts) and aborted; with this, captured in 7.5 s,
    # no contact. In the table's runs (world seeds 1-7) no SERVO estimate between the two gates
    # was more than 1.9 σ off the truth.
    orientation_reject_sigma: 3.0
    max_extrapolation_s: 1.0        # beyond, a fix (of a target seen drifting) is held where it was extrapolated to

  scan:
    # The first scan, from `stowed` (tool to +y, the wrist over the base): joint-space lines
    # through these waypoints of j2, j3, j4, j5, in order, then again from the first.
    # 1. The wrist swings the view to the front and up at the stowed fold (exp2_1 and exp3 are
    #    seen whole at 2.1-2.3 s) and part of the way back. j4 stops at 0.1: to 0.0 the 15 cm
    #    cage came within 2 mm of exp5's cube (14 mm now, test/scan_sweep.py).
    # 2. Look-out: the arm rises to j2 3.0, j3 1.4 (the forearm upright, the wrist 0.2 m up behind
    #    the shoulder) while the wrist turns to the first view. The heavy base pitches ~0.27 rad.
    #    (Back to the stowed wrist first: exp5 seen 0.6 s later; straight from the front view:
    #    exp5 not planned in one seed of four.)
    # 3. The wrist sweeps the front from up there. A target as close as exp5's (0.25 m from the
    #    stowed camera) is seen whole only from there: at the stowed fold the only whole views of
    #    it leave the cage 2-3 cm off the cube and every path to them touches it; the old sweep
    #    went on to the right and hit it at 8.1 s.
    # A target as close as exp1's (15 cm in front of the base) is swept by the cage in step 1 (at
    # 1.2 s): the light base scans through light_waypoints (below). Measured
    # (benchmarks/scan_coverage.py): see the README.
    joints: [j2, j3, j4, j5]
    waypoints: [[2.6, 2.6, 0.1, -0.9], [2.6, 2.6, 1.0, -0.3],
                [3.0, 1.4, 2.5, 2.2], [3.0, 1.4, 0.0, 1.6], [3.0, 1.4, -2.5, 2.2], [3.0, 1.4, -1.5, 1.2],
                [3.0, 1.4, 1.5, 1.2], [3.0, 1.4, 1.5708, 0.0], [2.6, 2.6, 1.5708, 0.0]]
    # A base this light (kg; the light preset, 1.874 kg) scans through light_waypoints instead: the
    # arm rises first, the wrist held (j3 unfolds to 0.5: the forearm up over the shoulder), and
    # the wrist sweeps from up there; back at the stowed fold, the front sweep comes last. The
    # light base turns ~3x as much as the heavy one, and the study captured neither of its
    # scenarios (exp1, exp2), so there is no time to beat there; what it must not do is touch a
    # target before seeing it. exp1's cube, 15 cm in front of the base face, is swept by the
    # front sweep's cage at 1.2 s; this rise keeps 6 cm from it and its second view (j4 -1.5,
    # j5 1.5) sees it whole 1.5 cm clear, the base turned 0.96 rad (pitched towards it). A target
    # the rise finds but cannot plan on (exp2's, 20 cm higher) is planned again at the stowed
    # fold: scan.reposition_pose, the rise retraced (the base turned back to ~0.1 rad).
    light_base_max_kg: 3.0
    light_waypoints: [[3.0, 0.5, 1.5708, 0.0], [3.0, 0.5, -1.5, 1.5], [3.0, 0.5, 0.0, 2.0],
                      [3.0, 0.5, 2.0, 1.5], [3.0, 0.5, 1.5708, 0.0], [2.6, 2.6, 1.5708, 0.0],
                      [2.6, 2.6, 0.1, -0.9], [2.6, 2.6, 1.0, -0.3], [2.6, 2.6, 1.5708, 0.0]]
    # A scan after a lost track holds the arm where it is and sweeps only the wrist
    rescan_joints: [j4, j5]
    rescan_waypoints: [[0.0, -0.9], [0.0, -0.4], [0.7, -0.6], [0.7, -1.3], [0.0, -1.4], [-0.7, -1.3], [-0.7, -0.6]]
    speed_fraction: 0.8
    # 1/s, joint-space P gain towards the waypoint (every scan of a base heavier than
    # light_base_max_kg). Near each waypoint the slowest joints leave the speed_fraction cap for
    # the gain's exponential tail, down to waypoint_tolerance_rad: at 10 the heavy look-out's views
    # come 0.6-0.9 s sooner than at 3 (benchmarks/scan_coverage.py: exp4 and exp5_1 seen whole at
    # 6.56 s, 7.46 and 7.20 at 3; exp2_1 and exp3 as before).
    gain: 10.0
    # The light base's scans: at 10, exp2's find on the rise came where no way back to the stowed
    # fold kept 1.5 cm from its cube (world seeds 2 and 3: ABORT; docs/experiments-log.md)
    light_gain: 3.0
    waypoint_tolerance_rad: 0.03
    timeout_s: 40.0
    keep_out_m: 0.3                 # lost with the TCP closer than this to the last fix: back off first
    retreat_speed_m_s: 0.05
    # A back-off that gains less than backoff_progress_m in backoff_stall_s is blocked (a joint
    # limit: the kinematic test's SERVO pose stopped at 0.21 m): the wrist sweeps from there.
    backoff_progress_m: 0.002
    backoff_stall_s: 1.0
    # A new track's first estimates can be centimetres off (exp3: 2.5 cm, σ 13 mm) and a plan on
    # them is re-planned mid-transit: hold still, the target in view, until σ is below
    # approach.plan_max_std_m, for at most this long.
    settle_timeout_s: 1.5
    # A track still settling after settle_look_after_s: the wrist (j4-j6) turns the laser's beam
    # onto the fix, so that the laser ranges the cube. From the view it was found in the beam can
    # miss it, and the depth then rests on the box size alone (exp2: σ 12-20 mm and 1.9 cm off
    # after the whole settle; with the look: 3 mm off, σ 5 mm, 0.14 s later). Tracks that settle
    # at once (exp2_1, exp3: 0.1-0.15 s) keep the view they were found in, and their plans. The
    # cage turns with the view: the look stops short of approach.clearance_m from the cube.
    settle_look_after_s: 0.3
    settle_look_gain: 2.0
    settle_look_rate_rad_s: 0.5
    # No feasible approach from where the target was found (once a track; '' aborts at once): the
    # joints' straight line to this pose of robot.yaml, its wrist turned to keep the laser on the
    # fix, then a look at the target until an estimate carries the cube's attitude (at most
    # reposition_look_s), and the plan is made again. Zero momentum makes the base's attitude a
    # function of the joints' path, so retracing the scan's rise turns the base back: exp4, found
    # at the look-out with the heavy base pitched 0.27 rad, has no capture pose in reach there
    # (the shoulder 2.7 cm further from it); back at stowed the base is within 0.04 rad of its
    # start. The view from there also tells the yawed cube's attitude, without which no approach
    # fits it. Not taken when the line comes within approach.clearance_m of the cube, or when it
    # is not predicted to turn the base back.
    reposition_pose: stowed
    reposition_look_s: 3.0

  approach:
    # Candidate approach directions (unit, world; the tool comes in along it): face normals of an
    # axis-aligned cube, and the line of sight from the shoulder ("radial"). The plan (IK of the
    # pre-capture and capture poses) picks the feasible one nearest to the current joints.
    # A radial approach meets an axis-aligned cube obliquely (26° in exp2_1), its cross-section
    # 0.067 m half: the tilt levels below reach it with the cage squared to the cube's faces.
    # Face normals are in the cube's frame (the world axes unless the estimate carries an orientation).
    directions: [[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]]
    max_tilt_rad: 0.14              # a face normal may lean this far towards the line of sight (8°: the cube's cross-section grows to 0.0565 m half)
    # The face normals also lean further, while the cube's silhouette across the tool axis stays
    # fit_margin_m inside the cage (inner half width 0.075 m, robot.yaml: a face leant up to ~28°
    # fits); the cage's roll then minimises that silhouette (procan_ros/rmrc.py cage_rotation).
    # Every level up to the last extra tilt is planned and the lowest score wins: a larger lean
    # can keep the arm more upright and turn the base less (exp2_1 from the stowed fold: 0.11 rad
    # predicted at 25°, nearly the line of sight, against 0.35 with the levels held to 16°; the
    # whole graph 0.085 rad against 0.178). The fallback levels only when none of those is
    # feasible (exp4: the yawed cube, 62 cm out).
    extra_tilts_rad: [0.21, 0.28, 0.42, 0.56]
    fallback_tilts_rad: [0.7]
    # Each lean is also planned turned this far about the face normal, aside of the line of
    # sight (0: towards it). From exp3's find pose (J1 at 3.0 rad) every lean towards the line of
    # sight needs J1 turned ~3.1 rad; 32° at 40° aside keeps J1 near π: whole graph 9.3 s and
    # 0.38 rad against 13.1 s and 0.69 (test_a_lean_aside_of_the_line_of_sight_...).
    lean_azimuths_rad: [0.0, 0.7, -0.7]
    # A plan whose predicted servo leg needs joint rates above ω / this is rejected (the RMRC's
    # scale of its rates over rmrc.speed_fraction below this; a singularity slow-down or a
    # joint's slow zone counts too): exp5_1's 32°-aside plan (0.16: 6 ω) stalled 19-21 cm out.
    # 0.316 = the scale 0.3 at the former 0.95 ω cap (the same legs where the speed binds).
    min_leg_speed_scale: 0.316
    # ... unless the same leg keeps within that at one of these fractions of the servo's advance
    # speed (servo.advance_speed_m_s), tried in order (the plan records it; SERVO ramps at it only
    # with servo.follow_plan_leg_speed, else from the nominal speed, governed by the joints). The
    # leg's time is not in the plan score (it never was). exp5_1's 32°-aside leg (J1 turns 1.4 rad
    # in 14 cm) needs ~6 ω at 0.06 m/s; at 0.03 m/s the whole graph captured with it at 17.0 s,
    # 0.263 rad until the capture (the scan's rise), against 13.1 s / 0.382 with "tilted 16°".
    # (0.75 still fails. servo.blind_advance_s is not scaled: at the slower speed a track lost
    # inside the clear depth covers half the distance blind before the arm holds.)
    slow_leg_fractions: [0.5]
    fit_margin_m: 0.006
    # Once planned, a change of the cube's attitude (a certain estimate in APPROACH or SERVO, or
    # an uncertain one far from the planned axes in SERVO, estimate.orientation_reject_sigma)
    # that leaves less than this inside the cage along the plan's direction at any roll sends
    # the cycle back to SCAN, which plans again. exp5_1 with the cube pitched 25° (not a study
    # scenario) was planned on the world axes; the certain attitude came in APPROACH and left
    # 7.6 cm half width across the cage (inner 7.5): 1 contact, ABORT at a joint limit.
    refit_margin_m: 0.003
    standoff_m: 0.14                # pre-capture TCP this far before the target centre (cage mouth 6.4 cm past the TCP clears a 5-7 cm half cube)
    # then these, in order, each only when no plan is feasible at the one before: the shorter
    # straight servo leg turns the base less, but from some find poses nothing clears the cube
    # at 14 cm (exp2_1's earliest, ground-truth stand-in: 30 paths clipped)
    fallback_standoffs_m: [0.16]
    # The first standoff only for a transit predicted within standoff_max_transit_s: a longer one
    # drifts further from its free-floating prediction (exp3's 6.7 s transit, J1 turning 3.3 rad,
    # touched the cube at 14 cm in the whole graph and lost the track in another run; exp2_1's
    # 2.5 s and exp5_1's 1.3 s arrive as predicted). The rejection falls through to the fallback.
    standoff_max_transit_s: 4.0
    gain: 2.5                       # 1/s, joint-space P gain towards the plan's waypoints
    speed_fraction: 0.88            # of ω, as rmrc.speed_fraction (the PWM counts' 100 ms ripple)
    cruise_fraction: 0.15           # of ω: the joint-space move does not crawl below this before its waypoint
    replan_shift_m: 0.02            # the target estimate moved this far (world): plan again ...
    plan_max_std_m: 0.006           # ... if it is this certain (σ, largest axis; also needed for the first plan)
    replan_abort_shift_m: 0.08      # ... and when no new plan is found: keep the old one (SERVO corrects) unless it moved this far
    # A new plan found for a shift below replan_abort_shift_m replaces the one being followed only
    # if its predicted base rotation is at most this much above that plan's, or if the rest of
    # that plan's path would come within clearance_m of the cube where it is now estimated;
    # otherwise the plan is kept and SERVO corrects the shift, as after a failed re-plan (exp1,
    # world seed 1: a 2.0 cm shift mid-transit re-planned 1.204 -> 1.708 rad predicted, and the
    # base turned 1.68 rad until the capture).
    replan_rotation_margin_rad: 0.1
    predict_step_s: 0.1             # free-floating path prediction step
    predict_iterations: 3           # re-solve the pre-capture pose for the predicted base pose this often
    # ... and on, up to predict_iterations_max, while the path's predicted end is still further
    # than predict_tolerance_m from the pre-capture pose. Where the base turns as much as the arm
    # (the light base) each re-solve turns it further and the iteration creeps: exp2's paths from
    # the stowed fold ended 2.6-3.3 cm off after 3 re-solves, 0.4-0.6 cm after 12. The heavy
    # base's plans end within 5 mm after the first 3 and are unchanged.
    predict_iterations_max: 12
    predict_tolerance_m: 0.005
    arrive_position_m: 0.02         # pre-capture reached (or the plan's joints reached): hand over to SERVO
    arrive_axis_rad: 0.1
    timeout_s: 25.0
    ik_seeds:
      - [0.0, 1.2, 1.6, 0.0, -1.2, 0.0]
      - [0.0, 0.8, 1.0, 0.0, 0.2, 0.0]
      - [0.0, 1.8, 2.2, 0.0, -1.2, 0.0]
      - [3.14, 1.2, 1.6, 0.0, -1.2, 0.0]
    random_seeds: 12                # plus this many random (deterministic) IK starts; the seeds above are also tried turned to face the target
    candidates_per_direction: 2     # IK solutions per direction (nearest the current joints) whose paths are predicted
    max_plan_error_m: 0.005         # an IK solution further than this from its goal is infeasible
    min_condition_margin: 8.0       # the planned capture pose needs κ below condition_stop − this
    blind_s: 4.0                    # the world-frame fix of a still target is used this long while the camera looks away
    # The cage and wrist keep this far from the cube (its estimated faces) on the way. 1 cm until
    # 2026-12-22: on an AMD EPYC the detector's boxes differ in their last bits, exp5_1's re-plan
    # took a path predicted 1.04 cm clear and its real cage panel touched the cube (every
    # lock-step run there); at 1.5 cm the table is captured as before, exp5_1 in 15.0 s (16.0).
    clearance_m: 0.015
    via_tolerance_rad: 0.08         # a via pose counts as passed within this (max joint error)
    # Plan score: predicted duration (s) + this × predicted max base rotation (rad). 10 until
    # 2026-12-24: exp5_1, its settling look turning the view, then took a plan leaning 40° aside
    # (predicted 0.341 rad) and was captured in 14.5 s with 0.283 rad γ until the capture, above
    # half the study's 0.551; with 20 the plan from there leans 40° with the wrist first (0.299),
    # 16.4 s / 0.267 β. Every other scenario of the table plans the same with 10 and 20.
    # 30 since 2026-12-25 (fifth session): exp5_1, world seed 4, took a plan leaning 16° on a
    # line (predicted 0.351 rad) over the one leaning 24° with the wrist first (0.312), 0.8 s
    # longer, and was captured in 12.5 s with 0.283 rad γ, above half the study's; with 30 it
    # takes the second, 14.0 s / 0.273 β.
    rotation_cost: 30.0
    # The plan's approach directions are planned in this many worker processes (procan_ros/
    # plan_pool.py; no more than the machine's cores; 0 or 1: in the planner's own thread). The
    # plan is the same to the bit. 2 on this 2-core machine (benchmarks/plan_benchmark.py, three
    # alternations, best of 2, 2026-12-19): exp2_1 2.8-3.5 s against 4.2-5.8 in one process,
    # exp3 3.9-4.0 against 4.7-8.3, exp2 3.8-4.4 against 6.3-8.3, exp5_1 4.7-7.1 against 9.8-11.5.
    plan_workers: 2

  servo:                            # reactive phase: PID on the fused error, GJM rates
    # Axes of the PID: depth along the approach direction, lateral and vertical across it.
    # Across: kp 3 (1.5 before). exp3's leant cage leaves the cube 5-7 mm a side; at 1.5 the
    # whole graph's cube sat 3-12 mm off the tool axis in the servo leg and the panels touched it
    # (5 contacts at 0.95 ω, 14 and ABORT at 0.88 ω); at 3: 1-4 mm off, no contact.
    lateral: {kp: 3.0, ki: 0.2, kd: 0.05}
    vertical: {kp: 3.0, ki: 0.2, kd: 0.05}
    depth: {kp: 1.2, ki: 0.1, kd: 0.05}
    integral_limit_m: 0.02          # anti wind-up: |∫e dt| per axis (m·s)
    derivative_filter_s: 0.1
    max_speed_m_s: 0.12             # |v_d| cap
    axis_gain: 2.5                  # 1/s, tool axis onto the approach direction
    max_axis_rate_rad_s: 0.8
    lateral_gate_m: 0.008           # advance in depth only when the lateral error is below this ...
    axis_gate_rad: 0.08             # ... and the tool axis within this of the approach direction
    retreat_lateral_m: 0.016        # lateral error above this with the cube near the mouth: back off
    # The same by the clearance of the robot to the (estimated) cube, inside the clear depth: a
    # face leant 12-16° fills the cage to fit_margin_m, so the lateral gate alone let the cage
    # touch the cube (exp5_1: 2-3 mm to spare at 3-6 mm lateral error, then contact).
    advance_clearance_m: 0.003
    retreat_clearance_m: 0.001
    clear_depth_m: 0.14             # the mouth clears the cube while the depth to go is above this
    advance_speed_m_s: 0.06         # depth reference ramp
    # ... where the joints' speed caps bound the last cycle, the advance the RMRC realised then
    # (m/s along the axis, relative to the target; the alignment across it goes first:
    # rmrc.resolve_rates_advance_last), at least this share of the nominal speed: a ramp that runs
    # ahead of a speed-limited arm adds its lead to the command
    # (exp1 world seed 1 at 6 cm/s and λ 0.03: the reference 2.5 cm ahead of the arm). Not in the
    # GJM's slow-down, where the arm is meant to stop short (exp1: 1.0 s later to the capture).
    advance_min_scale: 0.25
    # false: every leg's ramp starts from advance_speed_m_s and the governed ramp above slows it
    # where the joints cannot keep up. true: a plan whose leg was only feasible at a fraction of
    # that speed (approach.slow_leg_fractions) ramps at that fraction throughout. Whole graph,
    # world seed 1: exp5_1 14.4 s (15.3 at the plan's 3 cm/s), exp1 19.9 s (21.8), no contact;
    # seeds 1-3 all seven captured, no contact.
    follow_plan_leg_speed: false
    retreat_speed_m_s: 0.03
    # The ramp's rate is fed forward (1: all of it): a PID alone trails a ramp by rate / kp (5 cm
    # at kp 1.2), and the last 4-5 cm then close exponentially (exp5_1: 2 s after the ramp ended).
    # The study preset has none (its PID as the study ran it).
    depth_feedforward: 1.0
    blind_advance_s: 1.5            # a stale track inside the clear depth: keep the last world fix this long
    stall_s: 4.0                    # no progress this long ...
    stall_progress_m: 0.003         # ... of more than this: out of reach / stuck
    timeout_s: 30.0

  capture:
    position_tolerance_m: 0.012     # |target − TCP| (the world locks within 0.03)
    velocity_tolerance_m_s: 0.02    # |relative velocity|, the velocity low-passed with this time constant:
    # from the measured joint rates it spikes to 2-4 cm/s for a cycle every few tenths of a second
    # at rest (exp5_1), and each spike restarted the dwell. The vector is filtered, then its norm
    # taken: the servos' PWM steps make joints step in turn whose TCP motions cancel, and the
    # filtered norm read 3-6 cm/s where the TCP closed at ~1 cm/s (exp5_1's dwell ~1 s late). (So
    # a TCP oscillating faster than ~0.1 s passes too; the 12 mm tolerance and the dwell bound it.)
    velocity_filter_s: 0.1
    dwell_s: 0.2
    close_timeout_s: 0.6            # no /tool/captured after closing: open, back to SERVO
    max_attempts: 3
    # PROCAN.md §5, step 7: the error stationary at the capture pose → close. Where the servo
    # cannot bring the TCP inside position_tolerance_m (stopped at the GJM's conditioning limit:
    # exp1's world seed 2 held 1.7 cm short at κ 31 > rmrc.condition_stop until the servo timeout)
    # but the error has stopped shrinking (no servo.stall_progress_m gained for stationary_s) within
    # stationary_tolerance_m, with the depth reference at the cube and the relative velocity
    # inside its tolerance, the tool closes there (the world locks within 0.03; 5 mm left for the
    # estimate's error). A miss counts as an attempt: open, back to SERVO, wait again.
    stationary_tolerance_m: 0.025
    stationary_s: 1.0

  retract:
    pose: stowed
    # Goal options: the fold of `stowed` with these joints left as at the capture (j1: exp3 works
    # behind the base, J1 ≈ π, no needless slew with the payload). Each option and path is
    # predicted with the payload; a path that brings the held cube within approach.clearance_m of
    # the robot (other than the cage) is rejected, and the best score (approach.rotation_cost)
    # wins. Turning the wrist to `stowed` swings the 2 kg payload and turns the base 0.45 rad
    # (exp2_1, the study's heavy base); folding j2/j3 with the wrist kept, hardly at all.
    keep_joint_options: [[j1], [j1, j4, j5, j6]]
    speed_fraction: 0.8             # of ω40 (payload; the servos' 15 mrad steps add up to 0.05 rad/s over 300 ms)
    gain: 2.0
    tolerance_rad: 0.03
    timeout_s: 40.0

  abort:
    base_clearance_m: 0.2           # a target centre closer to the base centroid: "target at the base"
    beyond_reach_m: 0.08            # further than this outside the reach bound: abort at once
    reach_margin_m: 0.003           # inside the bound by less than this counts as outside

  reach:                            # free-floating reach bound (procan_ros/reach_bound.py)
    samples: 400
    refine: 8
    seed: 7

presets:
  default: {}
  # The study's PID gains (PROCAN.md §5), read as v_d (m/s) = Kp e + Ki ∫e + Kd ė with e in m.
  study:
    servo:
      depth_feedforward: 0.0
      lateral: {kp: 0.1, ki: 0.01, kd: 0.01}
      depth: {kp: 0.1, ki: 0.01, kd: 0.01}
      vertical: {kp: 0.15, ki: 0.0, kd: 0.01}
