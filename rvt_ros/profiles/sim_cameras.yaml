# The simulated robot and its RGB-D cameras: `rvt-ros launch sim_cameras [NODE.PARAM:=VALUE ...]`,
# e.g. `rvt-ros launch sim_cameras sim_node.task:=stack_blocks sim_node.seed:=3 camera_node.rate_hz:=10.0`.
# use_sim_time is set on camera_node by the launcher (sim_node publishes /clock).
description: sim_node (pybullet world, /clock) + camera_node (front, left_shoulder, right_shoulder, wrist RGB-D)
nodes:
  - name: sim_node
    parameters:
      task: stack_blocks
      variation: 0
      seed: 0
    respawn: true
    respawn_delay: 1.0
  - name: camera_node
    parameters:
      rate_hz: 5.0
      width: 128
      height: 128
    respawn: true
    respawn_delay: 1.0
