# The paper's 50 m x 50 m room (config/paper_room.yaml: the same walls and target corner) with a
# small differential-drive robot instead of the paper's heading robot: state (x, y, yaw), yaw
# in 36 bins of 10 deg, actions = 3 forward speeds x 5 turn rates held for dt = 3 s (the
# decision period), Gaussian noise on speed and turn rate, the exact unicycle arc within a step
# (docs/design.md, "Heading tables"). 0.25 m cells: 200 x 200 x 36 = 1.44 M states.
# Why 3 s: one decision's motion (up to 1.5 m) spans several cells and its noise is wider than
# a cell, so the table's re-spreading of the robot over its landing cell no longer dominates
# (at 0.5 s the served values were 0.125 off the continuous robot on average and 29 % of
# cells optimistic by 0.1; at 3 s 0.025 and none). Why 36 bins: a 3 s step's heading noise
# (0.3 rad driving straight) is three bins wide, so 72 bins bought 0.006 of accuracy for 3.4x
# the time (docs/benchmarks.md, "The differential drive"). 100 steps are 300 s.
/**:
  ros__parameters:
    frame_id: map
    problems: [reach_avoid_max]
    horizon: 100
    default_horizon: 100
    threshold: 0.9
    method: dp
    # get_plan stamps one pose per system step
    plan:
      step_period: 3.0
    grid:
      origin: [0.0, 0.0]
      size: [50.0, 50.0]
      resolution: 0.25
      yaw_bins: 36
    system:
      type: unicycle
      dt: 3.0
      speeds: [0.0, 0.25, 0.5]
      turn_rates: [-1.0, -0.5, 0.0, 0.5, 1.0]
      # Gaussian noise held over a step, growing with the command (slip scales with the
      # wheels' speeds): std(speed) = speed_noise_std + speed_noise_per_speed |v|,
      # std(turn rate) = turn_rate_noise_std + turn_rate_noise_per_turn_rate |omega|
      #                  + turn_rate_noise_per_speed |v|; no floor, so a robot at rest stays
      # put. At 0.5 m/s straight: 0.05 m/s and 0.1 rad/s.
      speed_noise_std: 0.0
      speed_noise_per_speed: 0.1
      turn_rate_noise_std: 0.0
      turn_rate_noise_per_turn_rate: 0.1
      turn_rate_noise_per_speed: 0.2
      # exact points of each arc joined by chords for the swept check
      substeps: 8
    kernel:
      method: auto
      samples: 1000
      seed: 0
      start: cell
    safety:
      path: swept
    # certified bounds (docs/bounds.md, "The differential-drive robot"): off; with mode lower
    # these settings keep 0.78 of Omega(0.9) at 40 steps, for about 8x the nominal DP's time
    # (about 5 minutes on 2 cores) and 7 GB (estimated 9.5 GB; docs/benchmarks.md,
    # "Certified unicycle bounds")
    bounds:
      mode: none
      subboxes: 2
      yaw_subboxes: 2
      intervals: 64
      candidates: 1
    # a robot about 0.5 m across; walls on whole metres inflate onto 0.25 m cell edges, so a
    # cell is safe (all of it farther than 0.25 m from walls and the room's edge,
    # docs/design.md "Footprint") exactly when its centre is; on coarser grids the cells an
    # inflated wall cuts are unsafe
    robot:
      radius: 0.25
    safe_set:
      boxes: [0.0, 0.0, 50.0, 50.0]
    obstacles:
      boxes: [0.0, 34.0, 30.0, 35.0,
              20.0, 17.0, 50.0, 18.0,
              14.0, 0.0, 15.0, 10.0]
    # the dock in the top-left corner; any heading (yaw_tolerance pi). For "facing +x within
    # 20 deg" set yaw: 0.0 and yaw_tolerance: 0.349
    target:
      boxes: [0.0, 42.0, 8.0, 50.0]
      yaw: 0.0
      yaw_tolerance: 3.141592653589793
