"""One rclpy node per `*_node.py` (a thin adapter: message in, library call, message out), and the
helpers two nodes share (`episode`, `observation`, `pointcloud`, `sim_state`)."""
