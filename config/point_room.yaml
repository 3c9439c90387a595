# A holonomic point robot in a 20 m x 20 m room with one wall: state (x, y), actions = 8
# velocity vectors of 1 m/s (the compass directions) and standing still, each held for
# dt = 1 s with Gaussian noise on both velocity components; the motion within a step is the
# straight segment (exact for the swept check). 0.5 m cells: 40 x 40 = 1600 states, seconds to
# compute (docs/design.md, "Adding a system").
/**:
  ros__parameters:
    frame_id: map
    problems: [reach_avoid_max]
    horizon: 30
    default_horizon: 30
    threshold: 0.9
    method: dp
    plan:
      step_period: 1.0
    grid:
      origin: [0.0, 0.0]
      size: [20.0, 20.0]
      resolution: 0.5
    system:
      type: point_robot
      dt: 1.0
      velocities: [1.0, 0.0,  0.7071, 0.7071,  0.0, 1.0,  -0.7071, 0.7071,
                   -1.0, 0.0,  -0.7071, -0.7071,  0.0, -1.0,  0.7071, -0.7071,
                   0.0, 0.0]
      velocity_noise_std: 0.2
    kernel:
      method: auto
      samples: 1000
      seed: 0
      start: cell
    safety:
      path: swept
    robot:
      radius: 0.25
    safe_set:
      boxes: [0.0, 0.0, 20.0, 20.0]
    obstacles:
      # xmin, ymin, xmax, ymax: a wall across the middle with a 4 m gap on the right
      boxes: [0.0, 9.5, 16.0, 10.5]
    target:
      boxes: [0.0, 16.0, 4.0, 20.0]
