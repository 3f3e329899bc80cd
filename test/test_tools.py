"""The `rvt-ros` ROS client tools against real graphs: say reaches a subscriber, param changes a real
sim_node's parameter (and reset rebuilds with it), topics lists, echo resolves types and summarizes
images."""
from __future__ import annotations

import json
import subprocess
import sys
import threading

import numpy as np
import pytest
from conftest import wait_for

from rvt_ros.ros import tools


def rvt_ros(*args, env, timeout=120) -> subprocess.CompletedProcess:
    """Run the real command line tool (`python -m rvt_ros.cli ...`) on the test's domain."""
    return subprocess.run([sys.executable, "-m", "rvt_ros.cli", *args], env=env, capture_output=True, text=True, timeout=timeout)


# ------------------------------------------------------------------------------------- no processes
def test_coerce_parameter_follows_the_nodes_type():
    from rcl_interfaces.msg import ParameterType as T
    from rclpy.parameter import Parameter

    assert tools.coerce_parameter("rate_hz", "10", T.PARAMETER_DOUBLE).value == 10.0
    assert tools.coerce_parameter("rate_hz", "10", T.PARAMETER_DOUBLE).type_ == Parameter.Type.DOUBLE
    assert tools.coerce_parameter("seed", "3", T.PARAMETER_INTEGER).value == 3
    assert tools.coerce_parameter("gui", "true", T.PARAMETER_BOOL).value is True
    assert tools.coerce_parameter("task", "12", T.PARAMETER_STRING).value == "12"  # a string stays the text
    assert tools.coerce_parameter("cams", "[front, wrist]", T.PARAMETER_STRING_ARRAY).value == ["front", "wrist"]
    assert tools.coerce_parameter("xs", "[1, 2.5]", T.PARAMETER_DOUBLE_ARRAY).value == [1.0, 2.5]
    assert tools.coerce_parameter("new", "0.5", T.PARAMETER_NOT_SET).type_ == Parameter.Type.DOUBLE
    with pytest.raises(ValueError, match="seed is a integer parameter; 'abc' is not one"):
        tools.coerce_parameter("seed", "abc", T.PARAMETER_INTEGER)
    with pytest.raises(ValueError, match="gui"):
        tools.coerce_parameter("gui", "3", T.PARAMETER_BOOL)


def test_format_message_summarizes_images_and_long_arrays():
    from geometry_msgs.msg import Pose, PoseArray
    from sensor_msgs.msg import JointState, PointCloud2

    from rvt_ros.ros.common import numpy_to_image, sec_to_stamp

    depth = np.full((4, 6), 1.5, np.float32)
    depth[0, :3] = np.nan
    depth[1, 1] = 0.25
    text = "\n".join(tools.format_message(numpy_to_image(depth, "32FC1", sec_to_stamp(2.5), "front_optical_frame")))
    assert "stamp 2.500000000 frame 'front_optical_frame'" in text
    assert "6x4 32FC1, shape (4, 6) float32 min 0.25 max 1.5" in text and "nan 3" in text
    assert "data" not in text  # pixels are never printed

    js = JointState(name=[f"j{i}" for i in range(20)], position=[0.1] * 20)
    text = "\n".join(tools.format_message(js, max_items=4))
    assert "name: [j0, j1, j2, j3, ... (20 items)]" in text and "position: [0.1, 0.1, 0.1, 0.1, ... (20 items)]" in text
    poses = PoseArray(poses=[Pose(), Pose()])
    assert "poses: (2 items)" in "\n".join(tools.format_message(poses))
    cloud = PointCloud2(data=bytes(1000))
    assert "data: <1000 bytes>" in "\n".join(tools.format_message(cloud))


# ---------------------------------------------------------------------------------- real processes
def test_say_reaches_a_subscriber(ros_env, ros_client):
    from std_msgs.msg import String

    from rvt_ros.ros.qos import RELIABLE

    got = []
    ros_client.create_subscription(String, "/rvt/command", lambda m: got.append(m.data), RELIABLE)
    out = rvt_ros("say", "stack", "the red block on the green one", env=ros_env)
    assert out.returncode == 0, out.stderr
    assert "sent 'stack the red block on the green one' on /rvt/command: received by 1 subscriber(s)" in out.stdout
    wait_for(lambda: got, 10, what="the command")
    assert got == ["stack the red block on the green one"]


def test_say_waits_only_for_subscribers_it_can_match(ros_env, ros_client):
    """A transient-local reader can never match say's volatile writer: say does not wait for it,
    and delivers to the reader beside it that can."""
    from std_msgs.msg import String

    from rvt_ros.ros.qos import LATCHED, RELIABLE

    got = []
    ros_client.create_subscription(String, "/rvt/command", lambda m: got.append(m.data), RELIABLE)
    ros_client.create_subscription(String, "/rvt/command", lambda m: got.append(m.data), LATCHED)
    out = rvt_ros("say", "--timeout", "10", "hello", env=ros_env)
    assert out.returncode == 0 and "received by 1 subscriber(s)" in out.stdout, out.stderr
    wait_for(lambda: got, 10, what="the command")


def test_tools_stop_quietly_on_sigint_and_sigterm(ros_env):
    import signal
    import time

    for sig, code in ((signal.SIGINT, 130), (signal.SIGTERM, 143)):
        for args in (["say", "--timeout", "60", "hi"], ["echo", "/nobody_publishes", "--discovery", "60"]):
            proc = subprocess.Popen([sys.executable, "-m", "rvt_ros.cli", *args], env=ros_env, stdout=subprocess.PIPE,
                                    stderr=subprocess.PIPE, text=True)
            time.sleep(3.0)
            proc.send_signal(sig)
            out, err = proc.communicate(timeout=30)
            assert proc.returncode == code, (args, sig, err)
            assert "Traceback" not in err and "Warning" not in err, err


def test_say_without_subscriber_fails_clearly(ros_env):
    out = rvt_ros("say", "--timeout", "1", "hello", "--topic", "/rvt/nobody_listens", env=ros_env)
    assert out.returncode == 1
    assert "nobody subscribes to /rvt/nobody_listens after 1 s" in out.stderr
    assert f"ROS_DOMAIN_ID={ros_env['ROS_DOMAIN_ID']}" in out.stderr


def test_param_and_reset_on_a_real_sim_node(ros_env, launch_node):
    sim = launch_node("sim_node")
    out = rvt_ros("param", "sim_node", "seed", "--timeout", "60", env=ros_env)
    assert out.returncode == 0, out.stderr + sim.log()
    assert out.stdout.strip() == "/sim_node seed = 0 (integer)"

    out = rvt_ros("param", "sim_node", "seed", "3", env=ros_env)
    assert out.returncode == 0 and out.stdout.strip() == "/sim_node seed = 3 (integer)", out.stderr
    assert rvt_ros("param", "/sim_node", "seed", env=ros_env).stdout.strip() == "/sim_node seed = 3 (integer)"
    # An int given for a double parameter is sent as a double (the node would refuse an integer).
    out = rvt_ros("param", "sim_node", "success_check_hz", "20", env=ros_env)
    assert out.returncode == 0 and "= 20.0 (double)" in out.stdout, out.stderr
    out = rvt_ros("param", "sim_node", "seed", "three", env=ros_env)
    assert out.returncode == 1 and "seed is a integer parameter; 'three' is not one" in out.stderr

    # reset rebuilds the scene with the new seed and says so.
    out = rvt_ros("reset", env=ros_env)
    assert out.returncode == 0, out.stderr + sim.log()
    assert out.stdout.startswith("/sim/reset: ok: stack_blocks 0 3")
    assert sim.alive()


def test_param_and_reset_without_the_node_fail_clearly(ros_env):
    out = rvt_ros("param", "ghost_node", "x", "1", "--timeout", "1", env=ros_env)
    assert out.returncode == 1 and "no service /ghost_node/get_parameters after 1 s" in out.stderr
    out = rvt_ros("reset", "--timeout", "1", env=ros_env)
    assert out.returncode == 1 and "no service /sim/reset after 1 s" in out.stderr


def test_topics_and_echo_on_a_real_sim_node(ros_env, launch_node):
    sim = launch_node("sim_node")
    out = rvt_ros("echo", "/sim/episode", "--once", "--timeout", "60", "--discovery", "60", env=ros_env)
    assert out.returncode == 0, out.stderr + sim.log()
    header, data = out.stdout.splitlines()[:2]
    assert header == "--- /sim/episode #1 (std_msgs/msg/String)"  # latched: received though published before
    assert json.loads(data.removeprefix("data: "))["task"] == "stack_blocks"

    out = rvt_ros("topics", "-v", "--wait", "5", env=ros_env)
    assert out.returncode == 0, out.stderr
    assert "/clock" in out.stdout, out.stdout + out.stderr
    lines = {line.split()[0]: line.split()[1:] for line in out.stdout.splitlines()}
    assert lines["/clock"][0] == "rosgraph_msgs/msg/Clock"
    assert lines["/joint_states"][0] == "sensor_msgs/msg/JointState"
    assert lines["/panda_arm_controller/joint_trajectory"][0] == "trajectory_msgs/msg/JointTrajectory"

    out = rvt_ros("echo", "joint_states", "-n", "2", "--timeout", "30", env=ros_env)
    assert out.returncode == 0, out.stderr
    assert out.stdout.count("--- /joint_states #") == 2 and "panda_joint1" in out.stdout and "effort: [" in out.stdout

    out = rvt_ros("echo", "/no/such/topic", "--discovery", "2", env=ros_env)
    assert out.returncode == 1 and "no topic /no/such/topic after 2 s" in out.stderr and "topics: " in out.stderr


def test_echo_summarizes_an_image_topic(ros_env, ros_client):
    from sensor_msgs.msg import Image

    from rvt_ros.ros.common import numpy_to_image, sec_to_stamp
    from rvt_ros.ros.qos import RELIABLE_SHALLOW

    depth = np.linspace(0.5, 2.0, 128 * 128, dtype=np.float32).reshape(128, 128)
    depth[:10] = np.nan
    pub = ros_client.create_publisher(Image, "/cameras/front/depth/image_raw", RELIABLE_SHALLOW)
    stop = threading.Event()

    def publish():
        while not stop.wait(0.1):
            pub.publish(numpy_to_image(depth, "32FC1", sec_to_stamp(1.25), "front_optical_frame"))

    thread = threading.Thread(target=publish, daemon=True)
    thread.start()
    try:
        out = rvt_ros("echo", "/cameras/front/depth/image_raw", "--once", "--timeout", "30", env=ros_env)
    finally:
        stop.set()
        thread.join()
    assert out.returncode == 0, out.stderr
    lo = float(np.nanmin(depth))
    assert "--- /cameras/front/depth/image_raw #1 (sensor_msgs/msg/Image)" in out.stdout
    assert f"image: 128x128 32FC1, shape (128, 128) float32 min {lo:.6g} max 2" in out.stdout
    assert "nan 1280" in out.stdout
    assert len(out.stdout.splitlines()) == 3  # a header, a stamp line and a summary: no pixel dump
