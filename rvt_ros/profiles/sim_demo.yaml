# The demo graph (`make demo` / `rvt-ros demo` launches it, sends the task's command and writes
# pictures): `rvt-ros launch sim_demo policy_node.checkpoint:=DIR fusion_node.checkpoint:=DIR`,
# then `rvt-ros say "stack 2 red blocks"` (or publish std_msgs/String on /rvt/command).
# Give the same checkpoint to fusion_node, so the virtual views match its renderer (policy_node
# refuses views that do not). Without a trained checkpoint: policy_node.allow_untrained:=true
# fusion_node.image_size:=110 (a random cpu-preset model: it will not succeed).
# Record the run beside it with `rvt-ros record -o bags --use-sim-time` (same ROS_DOMAIN_ID).
description: sim_node + camera_node + fusion_node + policy_node (checkpoint) + executor_node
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
    respawn: true
  - name: fusion_node
    parameters:
      checkpoint: ""
      image_size: 110
    respawn: true
  - name: policy_node
    parameters:
      checkpoint: ""
      allow_untrained: false
      precision: fp32
    respawn: true
    respawn_delay: 1.0
  - name: executor_node
    parameters:
      backend: sim
    respawn: true
