"""Facts every layer shares, and nothing heavier than numpy and jsonschema (no torch, pybullet or
rclpy): the Panda's limits, joints and frames (franka), the workspace cube and its five views
(workspace), the JSON Schemas of the structured topics (schemas). docs/architecture.md has the layers."""
