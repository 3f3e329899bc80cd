# A ManiSkill3 task behind the pybullet world's topics (`make install-maniskill` first), with the
# fusion that turns its cameras into the policy's views. The world node is named sim_node, as in
# every graph, so the tools and clients find it: `rvt-ros launch maniskill_cameras
# sim_node.task:=stack_cube`, then `rvt-ros views` or `rvt-ros echo /sim/episode`.
description: maniskill_node (ManiSkill3 physics and cameras, as sim_node) + fusion_node
nodes:
  - name: sim_node
    executable: maniskill_node
    environment: maniskill
    parameters:
      task: pick_cube
      seed: 0
      rate_hz: 2.0
    required: true
  - name: fusion_node
    parameters:
      checkpoint: ""
    respawn: true
