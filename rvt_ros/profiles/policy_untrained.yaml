# The whole policy graph with an UNTRAINED cpu-preset model (interface tests, latency benchmarks):
# `rvt-ros launch policy_untrained`, then send a goal: `rvt-ros say "stack 2 red blocks"` (or
# publish std_msgs/String on /rvt/command). The actions are random: the executor refuses many.
# For the trained model: the sim_demo profile.
description: sim_node + camera_node + fusion_node (110 px, the cpu preset) + executor_node + policy_node (allow_untrained)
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
    parameters:
      image_size: 110
  - name: executor_node
  - name: policy_node
    parameters:
      checkpoint: none
      allow_untrained: true
