"""The QoS profiles of the topic contract (docs/architecture.md, QoS): every topic is reliable;
latched state is transient-local with depth 1. Light on purpose: the command-line tools load it
without the message conversions of rvt_ros.ros.common."""
from __future__ import annotations

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy


def reliable(depth: int) -> QoSProfile:
    """Reliable, volatile, the last `depth` messages queued."""
    return QoSProfile(depth=depth, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE, history=HistoryPolicy.KEEP_LAST)


def latched(depth: int) -> QoSProfile:
    """Reliable, transient-local: a late joiner gets the last `depth` messages."""
    return QoSProfile(depth=depth, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL, history=HistoryPolicy.KEEP_LAST)


#: Data we record or act on: reliable, a few messages deep.
RELIABLE = reliable(10)
#: Large messages (images, views): reliable but shallow, so a slow reader never queues seconds of data.
RELIABLE_SHALLOW = reliable(2)
#: Latched state (/sim/episode, statuses, camera_info, pose): late joiners get the last message.
LATCHED = latched(1)
