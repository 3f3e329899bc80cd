"""Episode-split recording, ROS-free: serialized messages in, one bag folder per episode out.

    rec = EpisodeRecorder(RecorderConfig(out_dir="bags"))
    rec.add_topic("/sim/episode", "std_msgs/msg/String", latched=True)
    rec.add_topic("/joint_states", "sensor_msgs/msg/JointState")
    rec.write("/joint_states", t_ns, cdr)          # any thread-safe caller order; one writer thread
    rec.status()                                    # dict for /recorder/status
    rec.close()                                     # closes the open bag (metadata.yaml written)

Episodes: a /sim/episode message whose (task, variation, seed, start_stamp) differs from the open
bag's closes that bag and opens `<out_dir>/<task>_v<variation>_s<seed>_t<start_stamp>` (a suffix _1,
_2 ... when it exists). Re-sent episode messages of the same episode (success changes) stay in the bag.
The newest message of every latched topic (camera_info, pose, /sim/episode) is written again at the
start of each new bag, so every bag carries its calibration and workspace. Messages that come before
any /sim/episode wait for it, up to `episode_wait_s` of log time counted from the first message
stamped after 0 (under sim time, 0 is "before the first /clock"); without one (a real robot) they
go to one bag named `recording_<wall time>` that is never split.
"""
from __future__ import annotations

import json
import re
import time
from dataclasses import asdict, dataclass
from pathlib import Path

from rvt_ros.core import topics
from rvt_ros.data.bag import EPISODE_KEY, RECORDER_KEY, BagWriter, typestore


@dataclass
class RecorderConfig:
    """out_dir: where bag folders go; compression: see rvt_ros.data.bag.COMPRESSION;
    split_on_episode: a new bag per /sim/episode change; episode_wait_s: how long (log time) messages
    wait for a first /sim/episode before recording starts without one; flush_interval_s: see BagWriter."""

    out_dir: str = "bags"
    compression: str = "storage"
    split_on_episode: bool = True
    episode_wait_s: float = 2.0
    flush_interval_s: float = 1.0
    prefix: str = ""


def episode_key(ep: dict) -> tuple:
    return (ep.get("task"), ep.get("variation"), ep.get("seed"), ep.get("start_stamp", None))


def episode_name(ep: dict) -> str:
    """A bag folder name for an episode: <task>_v<variation>_s<seed>_t<start_stamp s, 3 decimals>."""
    task = re.sub(r"[^A-Za-z0-9_.-]", "_", str(ep.get("task", "episode")))
    start = ep.get("start_stamp", ep.get("stamp", 0.0)) or 0.0
    return f"{task}_v{ep.get('variation', 0)}_s{ep.get('seed', 0)}_t{float(start):.3f}"


#: episode_name's pattern (a trailing _N tells apart two bags of one name).
EPISODE_NAME = re.compile(r"^(?P<task>.+)_v(?P<variation>\d+)_s(?P<seed>\d+)_t(?P<start>[\d.]+)(_\d+)?$")


def parse_episode_name(name: str) -> tuple[str, int, int] | None:
    """(task, variation, seed) of a bag folder named by episode_name, else None."""
    m = EPISODE_NAME.match(name)
    return (m["task"], int(m["variation"]), int(m["seed"])) if m else None


def decode_string(data: bytes) -> str:
    """The text of a serialized std_msgs/String."""
    return typestore().deserialize_cdr(bytes(data), "std_msgs/msg/String").data


class EpisodeRecorder:
    """See the module docstring. Not thread-safe: feed it from one thread (recorder_node's writer)."""

    def __init__(self, config: RecorderConfig | None = None, log=print):
        self.config = config or RecorderConfig()
        self.out_dir = Path(self.config.out_dir)
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self.log = log
        self.types: dict[str, tuple[str, bool]] = {}  # topic -> (msgtype, latched)
        self.latest_latched: dict[str, tuple[int, bytes]] = {}
        self.bag: BagWriter | None = None
        self.episode: dict | None = None
        self.closed_bags: list[str] = []
        self.pending: list[tuple[str, int, bytes]] = []
        self.first_pending_ns: int | None = None
        self.received = 0
        self.written = 0
        self.errors: list[str] = []

    # ------------------------------------------------------------------------------ topics
    def add_topic(self, topic: str, msgtype: str, latched: bool = False) -> None:
        self.types[topic] = (msgtype, bool(latched))
        if self.bag is not None:
            self.bag.add_topic(topic, msgtype, latched=latched)

    # ------------------------------------------------------------------------------ messages
    def write(self, topic: str, timestamp_ns: int, data: bytes) -> None:
        """One serialized message of an added topic at log time timestamp_ns."""
        self.received += 1
        if topic not in self.types:
            self._error(f"message on {topic}, which was never added")
            return
        if self.types[topic][1]:
            self.latest_latched[topic] = (timestamp_ns, bytes(data))
        if topic == topics.EPISODE and self.config.split_on_episode:
            try:
                ep = json.loads(decode_string(data))
            except (ValueError, TypeError) as e:
                self._error(f"unreadable /sim/episode ({e}); recording it into the open bag")
                ep = None
            if isinstance(ep, dict) and (self.episode is None or episode_key(ep) != episode_key(self.episode)):
                if self.bag is None or self.episode is not None:  # never split a bag started without episodes
                    self._open(ep, timestamp_ns, skip_latched=topic)
        if self.bag is None:
            self.pending.append((topic, timestamp_ns, bytes(data)))
            if self.first_pending_ns is None and timestamp_ns > 0:
                # log time 0 is "before the first /clock" under sim time: its jump to the sim's time
                # is not waiting, so the wait starts at the first real stamp
                self.first_pending_ns = timestamp_ns
            waited = self.first_pending_ns is not None and (timestamp_ns - self.first_pending_ns) * 1e-9 > self.config.episode_wait_s
            if waited or len(self.pending) > 100_000:
                self._open(None, timestamp_ns)
            return
        self._write(topic, timestamp_ns, data)

    def tick(self, now_ns: int) -> None:
        """Called periodically: starts an episode-less bag once episode_wait_s has passed."""
        if self.bag is None and self.first_pending_ns is not None and (now_ns - self.first_pending_ns) * 1e-9 > self.config.episode_wait_s:
            self._open(None, now_ns)

    def _write(self, topic: str, timestamp_ns: int, data: bytes) -> None:
        try:
            self.bag.write(topic, timestamp_ns, data)
            self.written += 1
        except Exception as e:  # noqa: BLE001 - a bad message must not stop the recording
            self._error(f"cannot write {topic}: {e}")

    def _open(self, episode: dict | None, timestamp_ns: int, skip_latched: str | None = None) -> None:
        self._close_bag()
        name = self.config.prefix + (episode_name(episode) if episode else "recording_" + time.strftime("%Y%m%d_%H%M%S"))
        path = self.out_dir / name
        k = 1
        while path.exists():
            path = self.out_dir / f"{name}_{k}"
            k += 1
        custom = {RECORDER_KEY: json.dumps(asdict(self.config))}
        if episode is not None:
            custom[EPISODE_KEY] = json.dumps(episode)
        self.bag = BagWriter(path, self.config.compression, custom_data=custom, flush_interval_s=self.config.flush_interval_s)
        self.episode = episode
        for topic, (msgtype, latched) in self.types.items():
            self.bag.add_topic(topic, msgtype, latched=latched)
        pending, self.pending, self.first_pending_ns = self.pending, [], None
        pending_topics = {t for t, _, _ in pending}
        start_ns = min([timestamp_ns] + [t for _, t, _ in pending])
        # Calibration and the workspace travel with every bag: re-write the newest latched messages
        # (their header stamps unchanged) at the bag's start.
        for topic, (_, data) in self.latest_latched.items():
            if topic != skip_latched and topic not in pending_topics:
                self._write(topic, start_ns, data)
        for topic, t_ns, data in pending:
            self._write(topic, t_ns, data)
        what = f"episode {episode_name(episode)}" if episode else "no /sim/episode: one bag for the whole recording"
        self.log(f"recording {path} ({what})")

    def _close_bag(self) -> None:
        if self.bag is not None:
            bag, self.bag = self.bag, None
            try:
                path = bag.close()
                self.closed_bags.append(str(path))
                self.log(f"closed {path}: {bag.message_count} messages")
            except Exception as e:  # noqa: BLE001
                self._error(f"closing {bag.path} failed: {e}")

    def _error(self, text: str) -> None:
        self.errors.append(text)
        del self.errors[:-20]
        self.log(f"error: {text}")

    # ------------------------------------------------------------------------------ state
    def status(self) -> dict:
        """State for /recorder/status (msg_schemas/recorder_status.schema.json minus the stamp)."""
        bag = self.bag
        return {
            "state": "recording" if bag is not None else ("waiting" if self.pending else "idle"),
            "bag": str(bag.path) if bag is not None else None,
            "episode": episode_name(self.episode) if self.episode else None,
            "topics": {t: i.count for t, i in bag.topics.items()} if bag is not None else {},
            "bag_messages": bag.message_count if bag is not None else 0,
            "bag_bytes": bag.bytes_written if bag is not None else 0,
            "received": self.received,
            "written": self.written,
            "closed_bags": list(self.closed_bags),
            "errors": list(self.errors[-5:]),
        }

    def close(self) -> list[str]:
        """Write whatever waits (into an episode-less bag), close the open bag; returns all closed bags."""
        if self.bag is None and self.pending:
            self._open(None, self.pending[-1][1])
        self._close_bag()
        return list(self.closed_bags)
