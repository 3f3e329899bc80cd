"""One episode of keyframe control, shared by the ROS nodes and in-process runs: the loop
(`loop`), its deciders (`deciders`) and the simulated environment (`sim_env`). No ROS."""
