# The demo graph (`make demo` / `rvt-ros demo` launches it, sends the task's command and writes
# pictures): `rvt-ros launch sim_demo`, then `rvt-ros say "turn the left tap clockwise"` (or
# publish std_msgs/String on /rvt/command). Both policy_node and fusion_node use the shipped checkpoint
# (checkpoint "": $RVT_ROS_CHECKPOINT, else the installed one, else the source tree's; each logs
# which). Another: policy_node.checkpoint:=DIR fusion_node.checkpoint:=DIR, the same for both, so
# the virtual views match its renderer (policy_node refuses views that do not).
# Record the run beside it with `rvt-ros record -o bags --use-sim-time` (same ROS_DOMAIN_ID).
description: sim_node + camera_node + fusion_node + policy_node (checkpoint) + executor_node
nodes:
  - name: sim_node
    parameters:  # a validation scene the shipped checkpoint solves: "turn the left tap clockwise"
      task: turn_tap
      variation: 1
      seed: 100001
    required: true
  - name: camera_node
    parameters:
      # on request only (/cameras/capture): the policy asks when it waits for views, so nothing
      # renders while it decides (bench decision: ~20 % faster decisions than at 5 Hz)
      rate_hz: 0.0
      width: 128
      height: 128
      # two processes render the four cameras at once while the policy, idle, waits for them
      render_processes: 2
    respawn: true
  - name: fusion_node
    parameters:
      checkpoint: ""
    respawn: true
  - name: policy_node
    parameters:
      checkpoint: ""
      allow_untrained: false
    respawn: true
    respawn_delay: 1.0
  - name: executor_node
    parameters:
      backend: sim
    respawn: true
