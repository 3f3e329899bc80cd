"""`rvt-ros launch`: start the nodes of a launch profile as child processes and keep them running.

There is no ros2 launch on PyPI, so this is ours. No rclpy here: the launcher only manages processes.

A profile is YAML (shipped ones live in rvt_ros/profiles/<name>.yaml)::

    description: sim_node + camera_node          # optional, printed at start
    use_sim_time: auto       # auto (default): true on every node but the world's when a world
                             # (sim_node, maniskill_node) runs
    nodes:
      - name: sim_node       # ROS node name (remapped with __node:=); unique in the profile
        executable: sim_node # rvt_ros.ros.nodes.<executable>, or a dotted module path; default: name
        parameters:          # ROS parameters, any YAML types; written to a params file
          task: stack_blocks
        respawn: true        # restart the node when it dies (default false)
        respawn_delay: 1.0   # seconds before the restart (default 1.0)
        required: false      # stop the whole launch when this node exits for good (default false)
        args: []             # extra command-line arguments placed before --ros-args
        active: true         # a managed node (policy_node, executor_node, expert_node) comes up
                             # active, after a respawn too; false holds it configured but inactive
                             # until `rvt-ros lifecycle NAME activate`
        environment: maniskill  # run in another Python environment (rvt_ros.core.environments.ENVIRONMENTS;
                             # default: the launcher's own)

Library use (tests, `make demo`)::

    with Launcher("sim_cameras", ["sim_node.task:=stack_blocks"]) as launch:
        launch.domain_id, launch.pid("sim_node"), launch.alive("camera_node"), launch.log("sim_node")

Each node runs in its own process group, with rvt_ros.ros.env.node_env() (Fast DDS profile, ament
prefix, the launch's ROS_DOMAIN_ID). Its stdout/stderr go to `<log_dir>/<name>.log` and, with
output="screen", to our stdout prefixed with `[name]`. Stopping sends SIGINT, then SIGTERM, then
SIGKILL, each after a timeout (a second Ctrl-C skips the waits), and then removes the Fast DDS
shared-memory files in /dev/shm that our children held and nobody holds any more (Fast DDS leaves
them behind after a SIGKILL); the same happens whenever a child dies. Should the launcher itself be
SIGKILLed, the children get SIGTERM from the kernel (PR_SET_PDEATHSIG), so none is left running.

The package, by concern: `profiles` (YAML -> NodeSpecs), `supervisor` (the Launcher), `fastdds`
(shared-memory cleanup), `cli` (`rvt-ros launch`).
"""
from rvt_ros.ros.launcher.cli import main
from rvt_ros.ros.launcher.fastdds import SHM_DIR, fastdds_shm_files, fastdds_shm_owners, remove_stale_fastdds_files
from rvt_ros.ros.launcher.profiles import NodeSpec, Profile, parse_override, shipped_profiles
from rvt_ros.ros.launcher.supervisor import Launcher

__all__ = [
    "SHM_DIR", "Launcher", "NodeSpec", "Profile", "fastdds_shm_files", "fastdds_shm_owners", "main", "parse_override",
    "remove_stale_fastdds_files", "shipped_profiles",
]
