# sim_demo's graph with a ManiSkill3 task in place of the pybullet world (`make install-maniskill`
# first): `rvt-ros launch maniskill_demo sim_node.task:=stack_cube sim_node.seed:=100003
# policy_node.checkpoint:=DIR fusion_node.checkpoint:=DIR` with a checkpoint trained on ManiSkill
# demonstrations (the shipped one knows only the pybullet suite, and refuses these commands), then
# `rvt-ros say "stack the red cube on the green cube"`. Success on /sim/episode is ManiSkill's.
description: maniskill_node (as sim_node) + fusion_node + policy_node (checkpoint) + executor_node
nodes:
  - name: sim_node
    executable: maniskill_node
    environment: maniskill
    parameters:
      task: pick_cube
      seed: 100000
      rate_hz: 0.0  # on request only (/cameras/capture), as in sim_demo
    required: true
  - name: fusion_node
    parameters:
      checkpoint: ""
    respawn: true
  - name: policy_node
    parameters:
      checkpoint: ""
      allow_untrained: false
    respawn: true
  - name: executor_node
    parameters:
      backend: sim
    respawn: true
