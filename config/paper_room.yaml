# The paper's example (Schmid & Lygeros, section 5): a robot that turns to a commanded heading
# and drives 3 m with N(0, pi/5) heading noise, in a 50 m x 50 m room with three interior walls
# and a target in the top-left corner; 1 m cells, 18 headings, horizon 100.
# The exact wall layout is not recoverable from the paper's figure; this is ours
# (docs/paper_reproduction.md). Coordinates: metres in the map frame (REP 103/105).
# The section '/**' applies to the node under any name and namespace (-r __node:=reach2,
# -r __ns:=/robot1), and the reach-ros CLI reads it as well.
/**:
  ros__parameters:
    frame_id: map
    problems: [reach_avoid_max, invariance_max]
    horizon: 100
    default_horizon: 100
    threshold: 0.9
    method: dp
    grid:
      origin: [0.0, 0.0]
      size: [50.0, 50.0]
      resolution: 1.0
    system:
      type: heading_robot
      step_length: 3.0
      heading_noise_std: 0.6283185307179586
      num_actions: 18
    kernel:
      method: auto
      samples: 1000
      seed: 0
    # A transition fails when the straight 3 m motion meets an inflated wall or leaves the
    # room, not only when it lands there (docs/design.md, "Path semantics").
    safety:
      path: swept
    # A robot about 1 m across. With the room's 1 m cells and walls on whole metres the
    # inflated boundaries fall on cell centres: the cells they cut are unsafe (part free),
    # and under swept semantics a cell is safe only if all of it is farther than 0.5 m from
    # every wall and the room's edge (docs/design.md, "Footprint"), which also drops the 6
    # cells that touch a wall's rounded end.
    robot:
      radius: 0.5
    safe_set:
      boxes: [0.0, 0.0, 50.0, 50.0]
    obstacles:
      # xmin, ymin, xmax, ymax per wall
      boxes: [0.0, 34.0, 30.0, 35.0,
              20.0, 17.0, 50.0, 18.0,
              14.0, 0.0, 15.0, 10.0]
    target:
      boxes: [0.0, 42.0, 8.0, 50.0]
