# A real Panda with fixed cameras and a wrist camera, all poses from one calibration file
# (rvt_ros.perception.calibration; procedure in docs/real-robot.md):
#   rvt-ros launch real_panda camera_pose_node.calibration_file:=calib.yaml \
#       policy_node.checkpoint:=DIR fusion_node.checkpoint:=DIR
# (a model trained on this robot's cameras; without them both nodes use the shipped sim-trained
# checkpoint, which has never seen a real scene, and log it)
# camera_pose_node publishes the fixed cameras' extrinsics latched and the wrist camera's pose at
# every depth image stamp (FK of panda_hand from /joint_states, interpolated, times the hand-eye
# transform). Camera drivers and ros2_control are not launched here (see real_single_camera.yaml for
# the remapping). fusion_node takes its camera list from the checkpoint. dry_run is TRUE by default.
description: camera_pose_node (calibration file, wrist FK) + fusion_node + policy_node + executor_node (ros2_control, dry_run)
use_sim_time: false
nodes:
  - name: camera_pose_node
    parameters:
      calibration_file: calibration.yaml
      max_gap_s: 0.1         # /joint_states at >= 100 Hz from the franka joint state broadcaster
    respawn: true
  - name: fusion_node
    parameters:
      cameras: [front, wrist]
      checkpoint: ""
      slop_s: 0.05
    respawn: true
  - name: policy_node
    parameters:
      checkpoint: ""
      allow_untrained: false
      capture_service: none
      views_timeout_s: 5.0
    respawn: true
  - name: executor_node
    parameters:
      backend: ros2_control
      dry_run: true
      speed_scale: 0.2
      accel_scale: 0.2
      jerk_scale: 0.02
    respawn: true
