"""/diagnostics (diagnostic_msgs/DiagnosticArray) from a node, about once a second, for the tools
that read it (rqt_robot_monitor, Foxglove's diagnostics panel, `rvt-ros diag`).

    self.diagnostics = Diagnostics(self, self.diagnose)   # in a node's __init__
    def diagnose(self) -> Health:
        return Health(WARN, "camera front: frame 0.9 s old", {"frame_age_front_s": 0.9})

The status is named "<node name>: <what it does>"; its values are strings (units in the key).
The timer runs on the steady clock, so a node under use_sim_time reports before the sim starts.
A diagnose() that raises is itself reported, as ERROR, with the exception.
"""
from __future__ import annotations

import threading
import time
from collections import deque
from dataclasses import dataclass, field

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.clock import Clock, ClockType

from rvt_ros.core import topics
from rvt_ros.ros.qos import reliable

OK, WARN, ERROR, STALE = (DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR, DiagnosticStatus.STALE)
LEVEL_NAMES = {OK: "OK", WARN: "WARN", ERROR: "ERROR", STALE: "STALE"}
PERIOD_S = 1.0


@dataclass
class Health:
    """One node's health: a level (OK | WARN | ERROR | STALE), one line why, and numbers."""

    level: int
    message: str
    values: dict = field(default_factory=dict)


class Counter:
    """Thread-safe counts of named events since start (refused commands, dropped frames, ...)."""

    def __init__(self):
        self._lock = threading.Lock()
        self.counts: dict[str, int] = {}

    def add(self, name: str, n: int = 1) -> None:
        with self._lock:
            self.counts[name] = self.counts.get(name, 0) + n

    def snapshot(self) -> dict[str, int]:
        with self._lock:
            return dict(self.counts)


class Rate:
    """Events over the last window_s of wall time: their rate (Hz) and the newest one's age (s)."""

    def __init__(self, window_s: float = 5.0):
        self.window_s = window_s
        self._lock = threading.Lock()
        self._times: deque = deque()
        self._first: float | None = None

    def tick(self) -> None:
        now = time.monotonic()
        with self._lock:
            self._first = now if self._first is None else self._first
            self._times.append(now)
            while self._times[0] < now - self.window_s:
                self._times.popleft()

    def rate_hz(self) -> float:
        now = time.monotonic()
        with self._lock:
            recent = [t for t in self._times if t >= now - self.window_s]
            span = min(self.window_s, now - self._first) if self._first is not None else 0.0
        return len(recent) / span if span > 0.5 else 0.0

    def age_s(self) -> float | None:
        with self._lock:
            return time.monotonic() - self._times[-1] if self._times else None


def _text(value) -> str:
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)


class Diagnostics:
    """Publishes diagnose() as one DiagnosticStatus on /diagnostics every PERIOD_S (steady clock)."""

    def __init__(self, node, diagnose, what: str = "", callback_group=None):
        self.node, self.diagnose = node, diagnose
        self.name = f"{node.get_name()}: {what}" if what else node.get_name()
        self.pub = node.create_publisher(DiagnosticArray, topics.DIAGNOSTICS, reliable(10))
        node.create_timer(PERIOD_S, self.publish, callback_group=callback_group, clock=Clock(clock_type=ClockType.STEADY_TIME))

    def publish(self) -> None:
        try:
            health = self.diagnose()
        except Exception as e:  # noqa: BLE001 - a broken health check is a diagnosis too
            health = Health(ERROR, f"diagnostics failed: {type(e).__name__}: {e}")
        status = DiagnosticStatus(level=health.level, name=self.name, message=health.message, hardware_id=self.node.get_name(),
                                  values=[KeyValue(key=str(k), value=_text(v)) for k, v in health.values.items()])
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = self.node.get_clock().now().to_msg()
        self.pub.publish(msg)
