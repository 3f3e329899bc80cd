"""Demonstration bags -> keyframe training samples. No ROS here (rosbags reads the bags).

    from rvt_ros.data.dataset import BagDataset, DatasetConfig
    ds = BagDataset(["bags/"], DatasetConfig(cameras=("front", "wrist")), cache_dir="cache/")
    len(ds); s = ds[0]            # a Sample (below); ds.skipped: [(bag, reason)] of unreadable bags
    samples = load_samples(bag, DatasetConfig())   # one bag, no cache

A Sample is one keyframe decision:
    points (N, 3) float32 m and colors (N, 3) float32 [0, 1]: the fused cloud of the observation,
        cropped to the workspace (rvt_ros.perception.fusion.fuse, the code fusion_node runs);
    command: str (the action's `command`, else the newest /rvt/command, else the episode description);
    proprio (4,) float32: rvt_ros.policy.proprio.make_proprio(gripper open as last commanded, the two
        finger positions of the joint state at the observation stamp, step k = keyframes executed);
    position (3,) m, quaternion (4,) x y z w (panda_link0, tool frame panda_grasptarget),
        gripper_open, ignore_collisions: the target keyframe action;
    observation_stamp s, step k, bag, source ("action" | "heuristic").

Keyframes come from /rvt/action (JSON, msg_schemas/keyframe_action.schema.json) when the bag has it,
each paired with the frame set stamped `observation_stamp` (header stamps, never receive time);
actions marked "perturbed" (recovery demonstrations) are no samples.
Without /rvt/action (or keyframes="heuristic") they come from rvt_ros.data.keyframes.discover over
/joint_states and /panda_hand_controller/joint_trajectory; keyframe k's observation is then the first
frame set stamped at or after keyframe k-1 (the episode's first frame set for k = 0), its target the
tool pose (PandaIK.forward) at keyframe k, ignore_collisions `heuristic_ignore_collisions`.

A bag without a topic the configuration needs raises MissingTopicError naming it; a corrupt or
truncated bag is reported in `BagDataset.skipped` and skipped. Preprocessed samples (cropped clouds,
not views) are cached as <cache_dir>/<bag>-<key>.npz, keyed by the bag's files and the settings.
"""
from __future__ import annotations

import bisect
import hashlib
import json
import struct
from collections import OrderedDict
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from rvt_ros.control.ik import PandaIK
from rvt_ros.core import franka, schemas, topics
from rvt_ros.core.images import camera_image
from rvt_ros.core.limits import MAX_STEPS
from rvt_ros.core.transforms import pose_message_matrix
from rvt_ros.core.workspace import Workspace
from rvt_ros.data.bag import BagError, find_bags, open_reader
from rvt_ros.data.keyframes import KeyframeConfig, command_open, discover
from rvt_ros.perception.fusion import CameraFrame, fuse
from rvt_ros.policy.proprio import make_proprio

CACHE_VERSION = 2


class MissingTopicError(BagError):
    """The bag lacks a topic the dataset needs; `topic` names it."""

    def __init__(self, bag, topic: str, why: str = ""):
        self.bag, self.topic = str(bag), topic
        super().__init__(f"{bag}: missing topic {topic}" + (f" ({why})" if why else ""))


@dataclass(frozen=True)
class DatasetConfig:
    """cameras: names to fuse (None = every camera in the bag); workspace_center/size_m: the cube to
    crop to (the checkpoint's); max_steps: proprio's; keyframes: "auto" (actions when the bag has
    them, else the heuristic), "actions" or "heuristic"; slop_s: how far an image's stamp may be from
    the observation stamp; voxel_size_m: optional down-sampling (0 = none, as fusion_node)."""

    cameras: tuple[str, ...] | None = None
    workspace_center: tuple[float, float, float] = tuple(Workspace.sim_table().center)
    workspace_size_m: float = float(Workspace.sim_table().size)
    max_steps: int = MAX_STEPS
    keyframes: str = "auto"
    slop_s: float = 0.01
    voxel_size_m: float = 0.0
    heuristic_ignore_collisions: bool = False
    keyframe: KeyframeConfig = field(default_factory=KeyframeConfig)

    def __post_init__(self):
        if self.keyframes not in ("auto", "actions", "heuristic"):
            raise ValueError(f"keyframes must be auto, actions or heuristic, not {self.keyframes!r}")
        if self.cameras is not None:
            object.__setattr__(self, "cameras", tuple(self.cameras))

    @classmethod
    def for_agent(cls, agent) -> "DatasetConfig":
        """The config whose samples a policy Agent reads: its checkpoint's cameras, its workspace
        cube and its episode length."""
        from rvt_ros.policy.checkpoint import camera_names  # lazy: policy.checkpoint loads torch; reading bags does not

        ws = agent.renderer.workspace
        cameras = camera_names(agent.checkpoint.config) if agent.checkpoint is not None else ()
        return cls(cameras=cameras or None, workspace_center=tuple(float(v) for v in ws.center),
                   workspace_size_m=float(ws.size), max_steps=agent.max_steps)

    @property
    def workspace(self) -> Workspace:
        return Workspace(center=self.workspace_center, size=self.workspace_size_m)

    def key(self) -> str:
        d = asdict(self)
        return hashlib.sha1(json.dumps(d, sort_keys=True, default=str).encode()).hexdigest()


@dataclass
class Sample:
    """One keyframe decision (see the module docstring)."""

    points: np.ndarray
    colors: np.ndarray
    command: str
    proprio: np.ndarray
    position: np.ndarray
    quaternion: np.ndarray
    gripper_open: bool
    ignore_collisions: bool
    observation_stamp: float
    step: int
    bag: str = ""
    source: str = "action"


# ------------------------------------------------------------------------------------ reading
def _header_stamp(raw: bytes) -> float:
    """Header stamp (s) of a serialized message that starts with std_msgs/Header, without decoding it."""
    little = raw[1] == 1
    sec, nsec = struct.unpack("<iI" if little else ">iI", bytes(raw[4:12]))
    return sec + nsec * 1e-9


@dataclass
class _Camera:
    depth: list = field(default_factory=list)  # [(stamp, log_ns)], sorted by stamp
    color: list = field(default_factory=list)
    poses: list = field(default_factory=list)  # [(stamp, T)]
    K: np.ndarray | None = None


@dataclass
class Episode:
    """What one bag holds, images by reference (loaded on demand)."""

    bag: Path
    episode: dict | None
    commands: list  # [(log_s, text)]
    actions: list  # dicts, by stamp
    joint_t: np.ndarray  # (T,) header stamps, s
    joint_q: np.ndarray  # (T, 9): 7 arm + 2 fingers
    joint_dq: np.ndarray
    hand_commands: list  # [(log_s, open)]
    cameras: dict
    topics: set


def _sorted_names(names) -> dict:
    return {n: i for i, n in enumerate(names)}


def read_episode(bag, config: DatasetConfig) -> Episode:
    """Pass 1 over a bag: everything but the image pixels. Raises BagError / MissingTopicError."""
    bag = Path(bag)
    with open_reader(bag) as reader:
        present = {c.topic for c in reader.connections}
        cams_in_bag = topics.cameras_in(present)
        wanted = list(config.cameras) if config.cameras is not None else cams_in_bag
        if not wanted:
            raise MissingTopicError(bag, topics.camera_topic("<name>", "depth"), "no camera in the bag")
        for cam in wanted:
            for kind in topics.CAMERA_KINDS:
                if topics.camera_topic(cam, kind) not in present:
                    raise MissingTopicError(bag, topics.camera_topic(cam, kind), f"camera {cam!r} is configured")
        if topics.JOINT_STATES not in present:
            raise MissingTopicError(bag, topics.JOINT_STATES, "proprio needs the finger positions")
        cams = {c: _Camera() for c in wanted}
        commands, actions, hand, episode = [], [], [], None
        jt, jq, jdq = [], [], []
        joint_order = list(franka.ARM_JOINTS) + list(franka.FINGER_JOINTS)
        for conn, log_ns, raw in reader.messages():
            topic = conn.topic
            camera = topics.parse_camera_topic(topic)
            if camera is not None:
                cam, kind = camera
                if cam not in cams:
                    continue
                if kind in ("depth", "color"):
                    lst = cams[cam].depth if kind == "depth" else cams[cam].color
                    lst.append((_header_stamp(raw), log_ns))
                elif kind == "camera_info":
                    cams[cam].K = np.asarray(reader.deserialize(raw, conn.msgtype).k, dtype=float).reshape(3, 3)
                elif kind == "pose":
                    m = reader.deserialize(raw, conn.msgtype)
                    cams[cam].poses.append((m.header.stamp.sec + m.header.stamp.nanosec * 1e-9, pose_message_matrix(m.pose)))
            elif topic == topics.JOINT_STATES:
                m = reader.deserialize(raw, conn.msgtype)
                idx = _sorted_names(m.name)
                if not all(n in idx for n in joint_order):
                    continue  # a partial joint state (e.g. another driver's): not ours
                pos, vel = np.asarray(m.position), np.asarray(m.velocity)
                order = [idx[n] for n in joint_order]
                jt.append(m.header.stamp.sec + m.header.stamp.nanosec * 1e-9)
                jq.append(pos[order])
                jdq.append(vel[order] if len(vel) == len(pos) else np.zeros(len(order)))
            elif topic == topics.ACTION:
                try:
                    actions.append(schemas.parse("keyframe_action", reader.deserialize(raw, conn.msgtype).data))
                except schemas.SchemaError:
                    continue  # the executor rejected it too
            elif topic == topics.COMMAND:
                commands.append((log_ns * 1e-9, reader.deserialize(raw, conn.msgtype).data))
            elif topic == topics.HAND_TRAJECTORY:
                m = reader.deserialize(raw, conn.msgtype)
                if m.points:
                    hand.append((log_ns * 1e-9, command_open(np.asarray(m.points[-1].positions), config.keyframe)))
            elif topic == topics.EPISODE and episode is None:
                try:
                    episode = json.loads(reader.deserialize(raw, conn.msgtype).data)
                except ValueError:
                    pass
    for cam, c in cams.items():
        c.depth.sort()
        c.color.sort()
        c.poses.sort(key=lambda e: e[0])
        if c.K is None:
            raise MissingTopicError(bag, topics.camera_topic(cam, "camera_info"), "no message")
        if not c.poses:
            raise MissingTopicError(bag, topics.camera_topic(cam, "pose"), "no message")
    if not jt:
        raise MissingTopicError(bag, topics.JOINT_STATES, "no message with the Panda's 9 joints")
    order = np.argsort(jt)
    actions.sort(key=lambda a: a["stamp"])
    return Episode(bag, episode, commands, actions, np.asarray(jt)[order], np.asarray(jq)[order], np.asarray(jdq)[order],
                   hand, cams, present)


_KEYS: dict[int, tuple[list, list]] = {}


def _keys(entries: list) -> list:
    """The stamps of a sorted [(stamp, x)] list, computed once per list (lists are final after reading)."""
    hit = _KEYS.get(id(entries))
    if hit is None or hit[0] is not entries or len(hit[1]) != len(entries):
        if len(_KEYS) > 4096:
            _KEYS.clear()
        hit = _KEYS[id(entries)] = (entries, [e[0] for e in entries])
    return hit[1]


def _nearest(entries: list, stamp: float, slop: float):
    """entries [(stamp, x)] sorted -> the entry nearest to stamp within slop, or None."""
    keys = _keys(entries)
    i = bisect.bisect_left(keys, stamp)
    best = None
    for j in (i - 1, i):
        if 0 <= j < len(entries) and abs(entries[j][0] - stamp) <= slop and (best is None or abs(entries[j][0] - stamp) < abs(best[0] - stamp)):
            best = entries[j]
    return best


def _pose_at(cam: _Camera, stamp: float, slop: float) -> np.ndarray:
    hit = _nearest(cam.poses, stamp, slop)
    if hit is not None:
        return hit[1]
    # a fixed camera's single latched pose serves every image; a moving camera must match
    if all(np.allclose(p, cam.poses[0][1], atol=1e-9) for _, p in cam.poses):
        return cam.poses[0][1]
    raise ValueError(f"no camera pose within {slop} s of {stamp:.6f}")


def frame_set_stamps(ep: Episode, slop: float) -> list[float]:
    """Stamps at which every configured camera has a depth and a colour image (within slop), sorted."""
    names = list(ep.cameras)
    ref = ep.cameras[names[0]]
    out = []
    for t, _ in ref.depth:
        ok = all(_nearest(ep.cameras[n].depth, t, slop) and _nearest(ep.cameras[n].color, t, slop) for n in names)
        if ok:
            out.append(t)
    return out


def load_frames(ep: Episode, stamps: list[float], slop: float) -> dict[float, list[CameraFrame]]:
    """Pass 2: the frame sets at the given stamps -> {stamp: [CameraFrame]} (stamps without images are left out)."""
    want: dict[tuple[str, int], tuple[float, str, str]] = {}
    for t in stamps:
        for name, cam in ep.cameras.items():
            for kind, lst in (("depth", cam.depth), ("color", cam.color)):
                hit = _nearest(lst, t, slop)
                if hit is not None:
                    want[(topics.camera_topic(name, kind), hit[1])] = (t, name, kind)
    images: dict[tuple[float, str, str], np.ndarray] = {}
    with open_reader(ep.bag) as reader:
        conns = [c for c in reader.connections if c.topic in {k[0] for k in want}]
        for conn, log_ns, raw in reader.messages(connections=conns):
            key = want.get((conn.topic, log_ns))
            if key is not None:
                m = reader.deserialize(raw, conn.msgtype)
                if abs(m.header.stamp.sec + m.header.stamp.nanosec * 1e-9 - key[0]) <= slop:
                    images[key] = camera_image(m, key[2])
    out = {}
    for t in stamps:
        frames = []
        for name, cam in ep.cameras.items():
            rgb, depth = images.get((t, name, "color")), images.get((t, name, "depth"))
            if rgb is None or depth is None:
                break
            frames.append(CameraFrame(name, t, rgb, depth, cam.K, _pose_at(cam, t, slop)))
        else:
            out[t] = frames
    return out


def _joint_index(ep: Episode, stamp: float) -> int:
    i = int(np.searchsorted(ep.joint_t, stamp))
    cands = [j for j in (i - 1, i) if 0 <= j < len(ep.joint_t)]
    return min(cands, key=lambda j: abs(ep.joint_t[j] - stamp))


def _command_at(ep: Episode, t: float, action: dict | None = None) -> str:
    if action is not None and action.get("command"):
        return action["command"]
    before = [c for tc, c in ep.commands if tc <= t + 1e-9] or [c for _, c in ep.commands]
    if before:
        return before[-1]
    if ep.episode and ep.episode.get("description"):
        return ep.episode["description"]
    raise MissingTopicError(ep.bag, topics.COMMAND, f"no command and no {topics.EPISODE} description")


def _commanded_open(ep: Episode, t: float, default: bool) -> bool:
    before = [o for tc, o in ep.hand_commands if tc <= t + 1e-9]
    return before[-1] if before else default


def _targets(ep: Episode, config: DatasetConfig) -> list[dict]:
    """The keyframe targets with their observation stamps, from actions or the heuristic."""
    use_actions = config.keyframes == "actions" or (config.keyframes == "auto" and ep.actions)
    if use_actions:
        if not ep.actions:
            raise MissingTopicError(ep.bag, topics.ACTION, "keyframes='actions'")
        out = []
        for k, a in enumerate(a for a in ep.actions if a.get("observation_stamp") is not None):
            out.append({"obs": float(a["observation_stamp"]), "position": a["position"], "quaternion": a["quaternion"],
                        "gripper_open": bool(a["gripper_open"]), "ignore_collisions": bool(a["ignore_collisions"]),
                        "step": k, "action": a, "source": "action"})
        for k, o in enumerate(out):  # proprio: the gripper as last commanded, i.e. by the previous action
            o["proprio_open"] = out[k - 1]["gripper_open"] if k else _commanded_open(ep, o["obs"], True)
        # A perturbed action (a recovery demonstration's mistake) was executed, so it counts in
        # the steps and the gripper state after it, but it is no target.
        return [o for o in out if not o["action"].get("perturbed")]

    finger_v = ep.joint_dq[:, 7:9]
    initial_open = bool(np.mean(ep.joint_q[0, 7:9]) > config.keyframe.open_threshold_m)
    kfs = discover(ep.joint_t, ep.joint_dq[:, :7], finger_v, ep.hand_commands, config.keyframe, initial_open)
    sets = frame_set_stamps(ep, config.slop_s)
    if not sets:
        raise BagError(f"{ep.bag}: no complete frame set of cameras {list(ep.cameras)}")
    ik = PandaIK()
    out, prev_t, prev_open = [], None, initial_open
    for k, kf in enumerate(kfs):
        after = [t for t in sets if prev_t is None or t >= prev_t - config.slop_s]
        if not after:
            break
        obs = after[0]
        pos, quat = ik.forward(ep.joint_q[kf.index, :7])
        out.append({"obs": obs, "position": np.asarray(pos), "quaternion": np.asarray(quat), "gripper_open": kf.gripper_open,
                    "ignore_collisions": config.heuristic_ignore_collisions, "step": k, "action": None, "source": "heuristic",
                    "proprio_open": _commanded_open(ep, obs, prev_open), "time_s": kf.time_s})
        prev_t, prev_open = kf.time_s, kf.gripper_open
    return out


def load_samples(bag, config: DatasetConfig = DatasetConfig(), report=None) -> list[Sample]:
    """Every keyframe sample of one bag (no cache). report(text) is told about dropped samples."""
    return load_episode_samples(bag, config, report)[1]


def load_episode_samples(bag, config: DatasetConfig = DatasetConfig(), report=None) -> tuple[dict | None, list[Sample]]:
    """(the bag's first /sim/episode as a dict or None, its samples)."""
    ep = read_episode(bag, config)
    targets = _targets(ep, config)
    frames = load_frames(ep, [t["obs"] for t in targets], config.slop_s)
    ws = config.workspace
    out = []
    for t in targets:
        fs = frames.get(t["obs"])
        if fs is None:
            if report:
                report(f"{bag}: step {t['step']}: no complete frame set at observation_stamp {t['obs']:.6f}; sample dropped")
            continue
        cloud = fuse(fs, ws, config.voxel_size_m)
        j = _joint_index(ep, t["obs"])
        proprio = make_proprio(t["proprio_open"], ep.joint_q[j, 7:9], t["step"], config.max_steps)
        out.append(Sample(cloud.points, cloud.colors, _command_at(ep, t["obs"], t["action"]), proprio,
                          np.asarray(t["position"], dtype=np.float32), np.asarray(t["quaternion"], dtype=np.float32),
                          bool(t["gripper_open"]), bool(t["ignore_collisions"]), float(t["obs"]), int(t["step"]), str(bag), t["source"]))
    return ep.episode, out


# ------------------------------------------------------------------------------------ cache
def cache_key(bag, config: DatasetConfig) -> str:
    bag = Path(bag).resolve()
    files = sorted((f.name, f.stat().st_size, f.stat().st_mtime_ns) for f in bag.iterdir() if f.is_file())
    text = json.dumps([CACHE_VERSION, str(bag), files, config.key()])
    return hashlib.sha1(text.encode()).hexdigest()[:16]


def save_samples(path, samples: list[Sample], episode: dict | None = None) -> None:
    n = [len(s.points) for s in samples]
    arrays = {
        "offsets": np.cumsum([0] + n).astype(np.int64),
        "points": np.concatenate([s.points for s in samples]) if samples else np.zeros((0, 3), np.float32),
        "colors": (np.concatenate([s.colors for s in samples]) * 255).round().astype(np.uint8) if samples else np.zeros((0, 3), np.uint8),
        "proprio": np.stack([s.proprio for s in samples]) if samples else np.zeros((0, 4), np.float32),
        "position": np.stack([s.position for s in samples]) if samples else np.zeros((0, 3), np.float32),
        "quaternion": np.stack([s.quaternion for s in samples]) if samples else np.zeros((0, 4), np.float32),
        "flags": np.array([[s.gripper_open, s.ignore_collisions] for s in samples], dtype=bool).reshape(-1, 2),
        "observation_stamp": np.array([s.observation_stamp for s in samples], dtype=np.float64),
        "step": np.array([s.step for s in samples], dtype=np.int64),
        "meta": np.array(json.dumps({"commands": [s.command for s in samples], "bag": samples[0].bag if samples else "",
                                     "sources": [s.source for s in samples], "episode": episode})),
    }
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp.npz")
    np.savez(tmp, **arrays)
    tmp.replace(path)


def read_cached(path, with_episode: bool = False, bag=None):
    """The samples of a save_samples() file; with_episode: (episode dict or None, samples).

    bag: the path the samples name as theirs (default: the one they were cached from). The key is
    the resolved folder, so one bag reached through a link shares the file."""
    with np.load(path) as z:
        meta = json.loads(str(z["meta"]))
        if bag is not None:
            meta["bag"] = str(bag)
        samples = _cached_samples(z, meta)
    return (meta.get("episode"), samples) if with_episode else samples


def _cached_samples(z, meta) -> list[Sample]:
    off = z["offsets"]
    pts, col = z["points"], z["colors"].astype(np.float32) / np.float32(255)
    return [Sample(pts[off[i]:off[i + 1]], col[off[i]:off[i + 1]], meta["commands"][i], z["proprio"][i], z["position"][i],
                   z["quaternion"][i], bool(z["flags"][i, 0]), bool(z["flags"][i, 1]), float(z["observation_stamp"][i]),
                   int(z["step"][i]), meta["bag"], meta["sources"][i]) for i in range(len(off) - 1)]


class BagDataset:
    """Samples of every bag under `paths` (bag folders or folders of them), in bag-name order.

    Missing topics raise MissingTopicError (a configuration error: fix the camera set or record the
    topic); a bag that cannot be read (corrupt, truncated, killed) is reported via `log` and listed in
    `skipped`. With cache_dir, samples are built once into npz files and loaded on demand (an LRU of
    `keep_bags` bags in memory); without, all are held in memory.

    bags[b]: the bag folders kept; episodes[b]: their /sim/episode dicts (None without); index[i] =
    (b, k): sample i is the k-th of bags[b]; bag_of(i) = b.
    """

    def __init__(self, paths, config: DatasetConfig = DatasetConfig(), cache_dir=None, log=print, keep_bags: int = 8):
        self.config = config
        self.cache_dir = Path(cache_dir) if cache_dir is not None else None
        self.log = log
        self.keep_bags = keep_bags
        self.skipped: list[tuple[str, str]] = []
        self.bags: list[Path] = []
        self.episodes: list[dict | None] = []
        self._index: list[tuple[int, int]] = []
        self._memory: OrderedDict[int, list[Sample]] = OrderedDict()
        self._files: list[Path | None] = []
        paths = [paths] if isinstance(paths, (str, Path)) else list(paths)
        for root in paths:
            for bag in find_bags(root):
                self._add(bag)

    def _add(self, bag: Path) -> None:
        cached = None
        if self.cache_dir is not None:
            try:
                cached = self.cache_dir / f"{bag.name}-{cache_key(bag, self.config)}.npz"
            except OSError as e:
                self._skip(bag, str(e))
                return
        try:
            if cached is not None and cached.exists():
                episode, samples = read_cached(cached, with_episode=True, bag=bag)
            else:
                episode, samples = load_episode_samples(bag, self.config, report=self.log)
                if cached is not None:
                    save_samples(cached, samples, episode)
        except MissingTopicError:
            raise
        except Exception as e:  # noqa: BLE001 - a bad bag must never end a training run
            self._skip(bag, f"{type(e).__name__}: {e}")
            return
        if not samples:
            self._skip(bag, "no keyframe samples")
            return
        b = len(self.bags)
        self.bags.append(bag)
        self.episodes.append(episode)
        self._files.append(cached)
        self._index += [(b, k) for k in range(len(samples))]
        self._remember(b, samples)

    def _skip(self, bag: Path, reason: str) -> None:
        self.skipped.append((str(bag), reason))
        self.log(f"skipping bag {bag}: {reason}")

    def _remember(self, b: int, samples: list[Sample]) -> None:
        self._memory[b] = samples
        self._memory.move_to_end(b)
        if self.cache_dir is not None:
            while len(self._memory) > self.keep_bags:
                self._memory.popitem(last=False)

    def __len__(self) -> int:
        return len(self._index)

    @property
    def index(self) -> list[tuple[int, int]]:
        return list(self._index)

    def bag_of(self, i: int) -> int:
        return self._index[i][0]

    def __getitem__(self, i: int) -> Sample:
        b, k = self._index[i]
        samples = self._memory.get(b)
        if samples is None:  # evicted (or keep_bags=0): from its npz
            samples = read_cached(self._files[b], bag=self.bags[b])
        self._remember(b, samples)
        return samples[k]

    def episode_samples(self, b: int) -> list[Sample]:
        return [self[i] for i, (bb, _) in enumerate(self._index) if bb == b]

    def bags_by_task(self, per_task: int | None = None) -> dict[str, list[int]]:
        """task -> the indices b of its bags (those whose /sim/episode names a task), in name order;
        with per_task, that many of them spread evenly over the list (all if there are fewer)."""
        bags: dict[str, list[int]] = {}
        for b, episode in enumerate(self.episodes):
            if episode and episode.get("task"):
                bags.setdefault(episode["task"], []).append(b)
        if per_task is None:
            return bags
        return {task: [found[i] for i in spread(len(found), per_task)] for task, found in bags.items()}


def spread(n: int, k: int) -> list[int]:
    """k indices spread evenly over range(n), first and last included (all of them if k >= n)."""
    return list(range(n)) if k >= n else sorted({int(round(i * (n - 1) / max(k - 1, 1))) for i in range(k)})
