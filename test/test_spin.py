"""rvt_ros.ros.common.run: a node stops cleanly on SIGINT, even while messages pour in."""
import signal
import subprocess
import sys
import threading
import time

import pytest
import rclpy
from std_msgs.msg import String

# a node under run(): it counts a topic's messages, or sleeps in its first callback if asked
PROGRAM = """
import sys, time
from rclpy.node import Node
from std_msgs.msg import String
from rvt_ros.ros.common import run

class Sink(Node):
    def __init__(self):
        super().__init__("sink")
        self.count = 0
        self.create_subscription(String, "/flood", self.on_message, 100)

    def on_message(self, msg):
        self.count += 1
        if self.count == 1:
            print("first", flush=True)
            if sys.argv[1] == "sleep":
                time.sleep(60)

    def close(self):
        print("closed", self.count, flush=True)

run(Sink)
"""


@pytest.fixture
def flood(ros_env):
    """Publishes 200 kB Strings on /flood as fast as it can while the test runs."""
    rclpy.init()
    node = rclpy.create_node("flooder")
    publisher = node.create_publisher(String, "/flood", 100)
    message, stop = String(data="x" * 200_000), threading.Event()

    def publish():
        while not stop.is_set():
            publisher.publish(message)

    thread = threading.Thread(target=publish)
    thread.start()
    yield
    stop.set()
    thread.join()
    node.destroy_node()
    rclpy.shutdown()


def start_sink(mode: str, env: dict) -> subprocess.Popen:
    proc = subprocess.Popen([sys.executable, "-c", PROGRAM, mode], env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    assert proc.stdout.readline().strip() == "first"
    return proc


def test_sigint_under_a_flood_of_messages_exits_cleanly(ros_env, flood):
    # The signal lands while the EventsExecutor hands messages to Python; raising there came out
    # of spin_once as a pybind11 RuntimeError (3 of 8 stops failed so before).
    for _ in range(6):
        proc = start_sink("count", ros_env)
        time.sleep(0.3)
        proc.send_signal(signal.SIGINT)
        out, code = proc.communicate(timeout=20)[0], proc.returncode
        assert code == 0 and "Traceback" not in out, out
        assert out.split()[0] == "closed" and int(out.split()[1]) > 1, out  # close() ran, after many messages


def test_a_second_signal_interrupts_a_callback_that_does_not_end(ros_env, flood):
    proc = start_sink("sleep", ros_env)
    proc.send_signal(signal.SIGINT)  # the first waits for the callback in progress
    with pytest.raises(subprocess.TimeoutExpired):
        proc.wait(timeout=2)
    proc.send_signal(signal.SIGTERM)
    out = proc.communicate(timeout=20)[0]
    assert "closed 1" in out, out  # cleanup still ran
