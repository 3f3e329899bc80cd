"""Robot control for the Panda, without ROS (executor_node adapts it):

- ik: PandaIK (Pinocchio damped least squares, seeded restarts, nearest-to-seed) and IKError.
- collision: the capsule model of the arm, obstacle clouds.
- self_collision: SelfCollision, distances between the links' collision hulls (pinocchio + coal).
- path: straight tool lines by dense IK with a continuity check.
- trajectory: toppra and Ruckig time parameterization, the jerk-limited stop.
- planner: MotionPlanner (line first, joint move fallback, collision-checked approach/detour).
- safety: action and trajectory validation. gripper: hand goals and grasp detection.
- executor: the keyframe executor state machine.
The robot's limits, joints and frames are rvt_ros.core.franka.
"""
