"""Everything that talks ROS 2 (the only layer that imports rclpy): the nodes (`nodes`), the
launcher and a process's ROS environment (`launcher`, `env`), message helpers (`common`), the
command-line tools (`tools`, `player`, `views_tool`), the clients (`eval_client`, `demo`) and the
benchmarks that drive a launched graph (`benchmarks`). See docs/architecture.md."""
