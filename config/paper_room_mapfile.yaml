# The paper's room of config/paper_room.yaml with its walls read from a map_server map
# (paper_room_map.yaml + paper_room_map.pgm: 1 m cells, free = 0, walls = 100) instead of
# obstacle boxes; both files give the same safe set and the same tables. A relative
# map.yaml_file resolves against the directory of this parameters file, so this works from
# the repository and from an install (share/reach_ros/config). The section key '/**' applies
# to the node under any name and in any namespace.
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
    safety:
      path: swept
    robot:
      radius: 0.5
    map:
      yaml_file: paper_room_map.yaml
    target:
      boxes: [0.0, 42.0, 8.0, 50.0]
