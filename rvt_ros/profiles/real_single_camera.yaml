# One real RGB-D camera + a real Panda under ros2_control; no sim (every node runs on wall time).
#   rvt-ros launch real_single_camera policy_node.checkpoint:=DIR fusion_node.checkpoint:=DIR \
#       camera_pose_node.translation:=[X,Y,Z] camera_pose_node.rotation_xyzw:=[X,Y,Z,W]
# (or camera_pose_node.calibration_file:=calib.yaml), then `rvt-ros say "..."`.
# Not launched here: the camera driver and the robot's ros2_control stack (they come from your ROS
# install). Remap the driver onto the names fusion_node reads, e.g. for realsense2_camera:
#   ros2 run realsense2_camera realsense2_camera_node --ros-args -p align_depth.enable:=true \
#     -r /camera/camera/color/image_raw:=/cameras/front/color/image_raw \
#     -r /camera/camera/aligned_depth_to_color/image_raw:=/cameras/front/depth/image_raw \
#     -r /camera/camera/color/camera_info:=/cameras/front/camera_info
# Depth must be registered to the colour image (one K): 16UC1 millimetres (0 = no return) or 32FC1
# metres. The checkpoint must have been trained with this one camera (`rvt-ros train --cameras front`;
# the shipped one, used when none is named, has four simulated cameras and will wait for them):
# fusion_node takes the camera list from the checkpoint. Keep the executor's workspace cube equal to
# the checkpoint's. dry_run is TRUE: the executor plans and publishes /executor/planned_path but
# never sends a trajectory. Set executor_node.dry_run:=false only after checking the paths in RViz.
description: camera_pose_node (static extrinsic) + fusion_node (16UC1) + policy_node + executor_node (ros2_control, dry_run)
use_sim_time: false
nodes:
  - name: camera_pose_node
    parameters:
      camera: front
      parent: panda_link0
      # panda_link0 <- front_optical_frame from your calibration (placeholder: the sim's front camera)
      translation: [1.25, 0.0, 0.75]
      rotation_xyzw: [-0.642416, -0.642416, 0.295469, 0.295469]
    respawn: true
  - name: fusion_node
    parameters:
      cameras: [front]
      checkpoint: ""
      slop_s: 0.05           # a real driver's colour and depth stamps differ by up to a frame
      stale_after_s: 1.0
    respawn: true
  - name: policy_node
    parameters:
      checkpoint: ""
      allow_untrained: false
      capture_service: none  # real cameras stream; there is no capture service
      views_timeout_s: 5.0
    respawn: true
  - name: executor_node
    parameters:
      backend: ros2_control  # /panda_arm_controller/joint_trajectory, /panda_hand_controller/joint_trajectory
      dry_run: true
      speed_scale: 0.2
      accel_scale: 0.2
      jerk_scale: 0.02
    respawn: true
