"""What every rvt_ros node shares (QoS profiles are rvt_ros.ros.qos; images are decoded by
rvt_ros.core.images): fast numpy -> message conversion (images, poses), JSON String helpers and a `run()` that spins a node and shuts down cleanly on SIGINT/SIGTERM."""
from __future__ import annotations

import signal
import sys
import threading

import numpy as np
import rclpy
from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseStamped
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor, SingleThreadedExecutor
from rclpy.experimental import EventsExecutor
from rclpy.signals import SignalHandlerOptions
from sensor_msgs.msg import Image
from std_msgs.msg import String

from rvt_ros.core import schemas
from rvt_ros.core.franka import BASE_FRAME
from rvt_ros.core.images import layout
from rvt_ros.core.memory import keep_freed_memory
from rvt_ros.core.transforms import matrix_pose


def numpy_to_image(array: np.ndarray, encoding: str, stamp: Time, frame_id: str = "") -> Image:
    """(H, W[, C]) array -> sensor_msgs/Image, copied as bytes (lists are ~100x slower)."""
    dtype, channels = layout(encoding)
    array = np.ascontiguousarray(array, dtype=dtype)
    msg = Image()
    msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    msg.height, msg.width = int(array.shape[0]), int(array.shape[1])
    msg.encoding = encoding
    msg.is_bigendian = 0
    msg.step = msg.width * channels * np.dtype(dtype).itemsize
    msg.data = array.tobytes()
    return msg


def pose_stamped(T: np.ndarray, stamp_s: float, frame_id: str = BASE_FRAME) -> PoseStamped:
    """(4, 4) transform frame_id <- child (m), time (s) -> PoseStamped (quaternion with w >= 0)."""
    t, q = matrix_pose(T)
    msg = PoseStamped()
    msg.header.stamp = sec_to_stamp(stamp_s)
    msg.header.frame_id = frame_id
    msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = map(float, t)
    msg.pose.orientation.x, msg.pose.orientation.y, msg.pose.orientation.z, msg.pose.orientation.w = map(float, q)
    return msg


def json_msg(schema: str, message: dict) -> String:
    """A std_msgs/String carrying `message`, validated against msg_schemas/<schema>.schema.json."""
    return String(data=schemas.dumps(schema, message))


def parse_json_msg(logger, schema: str, msg: String, topic: str, **log_options) -> dict | None:
    """The JSON object in `msg`, validated against `schema`; None (with the reason logged as an error,
    `log_options` e.g. throttle_duration_sec) when it does not parse or validate: never acted on."""
    try:
        return schemas.parse(schema, msg.data)
    except schemas.SchemaError as e:
        logger.error(f"ignoring {topic}: {e}", **log_options)
        return None


def stamp_to_sec(stamp: Time) -> float:
    return stamp.sec + stamp.nanosec * 1e-9


def stamp_ns(stamp: Time) -> int:
    """An exact key for a stamp (float seconds lose nanoseconds past about 100 days)."""
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def sec_to_stamp(t: float) -> Time:
    ns = int(round(t * 1e9))
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def run(node_factory, args=None, threads: int = 0) -> None:
    """Create the node and spin it until SIGINT/SIGTERM, then destroy it and shut down cleanly.

    threads 0: rclpy's EventsExecutor, every callback in one thread dispatched from C++. The Python
    executors rebuild their wait set in Python at every wake-up: at the sim's 120 Hz state topics
    that kept five idle nodes at 175 % of the 2 cores (docs/experiments/E024). A callback then must
    not wait for another one. threads >= 1: rclpy's Single/MultiThreadedExecutor, for a node whose
    callbacks run concurrently (executor_node reads the clock while it plans).
    `node_factory` is called after rclpy.init. A node may define `close()` for its own cleanup.
    We own the signals (rclpy's handler would invalidate the context under running callbacks) and
    spin in short slices, so a signal is acted on within 0.1 s even when the graph is idle. The
    first SIGINT/SIGTERM ends the loop after the callback in progress; a second one interrupts it.
    The first must not raise: an exception raised while the EventsExecutor is handing a message to
    Python surfaces as pybind11's "Unable to convert call argument" RuntimeError out of spin_once.
    """
    keep_freed_memory()
    rclpy.init(args=args if args is not None else sys.argv, signal_handler_options=SignalHandlerOptions.NO)
    stop = threading.Event()

    def request_stop(*_):
        if stop.is_set():
            raise KeyboardInterrupt
        stop.set()

    signal.signal(signal.SIGINT, request_stop)
    signal.signal(signal.SIGTERM, request_stop)  # the launcher's stop takes the same clean path
    node = None
    if threads == 0:
        executor = EventsExecutor()
    else:
        executor = SingleThreadedExecutor() if threads == 1 else MultiThreadedExecutor(num_threads=threads)
    try:
        node = node_factory()
        executor.add_node(node)
        while rclpy.ok() and not stop.is_set():
            executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        if node is not None and threads == 0:
            # the EventsExecutor's callback manager aborts the process ("Destroying callback manager
            # with callbacks remaining") if it goes while the node's entities are still registered
            executor.remove_node(node)
        executor.shutdown(timeout_sec=5.0)
        # rclpy 7.1's Executor.shutdown does not wait for in-flight callbacks; let the thread pool
        # finish them (dropping queued ones) before the node's entities are destroyed under them.
        pool = getattr(executor, "_executor", None)  # MultiThreadedExecutor only
        if pool is not None:
            pool.shutdown(wait=True, cancel_futures=True)
        # A callback made ready but never run is an rclpy Task around a coroutine never started;
        # cancel() closes it, else Python warns "coroutine ... was never awaited" at exit.
        for task, *_ in list(getattr(executor, "_tasks", [])):
            task.cancel()
        if node is not None:
            close = getattr(node, "close", None)
            if close is not None:
                close()
            node.destroy_node()
        rclpy.try_shutdown()
