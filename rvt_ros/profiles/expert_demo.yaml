# Scripted demonstrations through ROS: `rvt-ros launch expert_demo sim_node.seed:=3`, then publish
# the episode's description on /rvt/command; expert_node sends one keyframe per executor success,
# each decided from a frame set stamped after the arm settled (record with recorder_node beside it).
description: sim_node + camera_node + fusion_node + executor_node + expert_node
nodes:
  - name: sim_node
    parameters:
      task: stack_blocks
      variation: 0
      seed: 0
    required: true
  - name: camera_node
    parameters:
      rate_hz: 5.0
      width: 128
      height: 128
  - name: fusion_node
  - name: executor_node
  - name: expert_node
    parameters:
      camera: front
