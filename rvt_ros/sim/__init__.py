"""The simulator: pybullet world, Panda, task suite, trajectory controllers and RGB-D cameras (no ROS).

- rvt_ros.sim.world: World (physics + controllers + sim time), build_scene (the one scene builder:
  table + Panda + task props = f(task, variation, seed)), Scene, SceneState (one snapshot).
- rvt_ros.sim.tasks: the task registry (task_names, get_task, build_task, read_state) and Task.
- rvt_ros.sim.controller: JointTrajectoryController (joint_trajectory_controller semantics), ARM, HAND.
- rvt_ros.sim.panda: Panda (gear-coupled fingers, real Franka limits), JOINT_NAMES.
- rvt_ros.sim.camera: CameraSpec, DEFAULT_CAMERAS, camera_specs, render, render_frames, Frame.
- rvt_ros.sim.mirror: Mirror (camera_node's render-only copy of the sim).
"""
