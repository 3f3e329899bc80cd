"""`rvt-ros launch`: start the nodes of a launch profile as child processes and keep them running.

There is no ros2 launch on PyPI, so this is ours. No rclpy here: the launcher only manages processes.

A profile is YAML (shipped ones live in rvt_ros/profiles/<name>.yaml)::

    description: sim_node + camera_node          # optional, printed at start
    use_sim_time: auto       # auto (default): true on every node but sim_node when a sim_node runs
    nodes:
      - name: sim_node       # ROS node name (remapped with __node:=); unique in the profile
        executable: sim_node # rvt_ros.ros.nodes.<executable>, or a dotted module path; default: name
        parameters:          # ROS parameters, any YAML types; written to a params file
          task: stack_blocks
        respawn: true        # restart the node when it dies (default false)
        respawn_delay: 1.0   # seconds before the restart (default 1.0)
        required: false      # stop the whole launch when this node exits for good (default false)
        args: []             # extra command-line arguments placed before --ros-args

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
"""
from __future__ import annotations

import argparse
import contextlib
import ctypes
import dataclasses
import fcntl
import importlib.util
import os
import signal
import subprocess
import sys
import threading
import time
from importlib import resources
from pathlib import Path

import yaml

from rvt_ros.ros.env import claim_domain_id, node_env

SIM_EXECUTABLE = "sim_node"
_NODE_KEYS = {"name", "executable", "parameters", "respawn", "respawn_delay", "required", "args"}
_PROFILE_KEYS = {"description", "use_sim_time", "nodes"}


# --------------------------------------------------------------------------------------------- profiles
@dataclasses.dataclass
class NodeSpec:
    """One node of a profile (see the module docstring for the YAML keys)."""

    name: str
    executable: str = ""
    parameters: dict = dataclasses.field(default_factory=dict)
    respawn: bool = False
    respawn_delay: float = 1.0
    required: bool = False
    args: list = dataclasses.field(default_factory=list)

    def __post_init__(self):
        self.executable = self.executable or self.name

    @property
    def module(self) -> str:
        """The Python module run with `python -m`: rvt_ros.ros.nodes.<executable>, or a dotted path as is."""
        return self.executable if "." in self.executable else f"rvt_ros.ros.nodes.{self.executable}"


@dataclasses.dataclass
class Profile:
    """A launch profile: named nodes with parameters and restart policy."""

    name: str
    nodes: list
    description: str = ""
    use_sim_time: object = "auto"  # "auto", True or False
    path: str = ""

    @classmethod
    def load(cls, profile: "str | Path | Profile | dict") -> "Profile":
        """A shipped profile name (`sim_cameras`), a YAML path, a dict, or a Profile (copied)."""
        if isinstance(profile, Profile):
            return dataclasses.replace(profile, nodes=[dataclasses.replace(n, parameters=dict(n.parameters)) for n in profile.nodes])
        if isinstance(profile, dict):
            return cls.from_dict(profile, name="<dict>")
        path = Path(profile)
        if not (path.suffix in (".yaml", ".yml") or path.exists()):
            shipped = resources.files("rvt_ros") / "profiles" / f"{profile}.yaml"
            if not shipped.is_file():
                raise ValueError(f"no profile {str(profile)!r}: not a file, and not one of the shipped profiles {shipped_profiles()}")
            path = Path(str(shipped))
        if not path.is_file():
            raise ValueError(f"profile file {str(path)!r} does not exist")
        with open(path) as f:
            data = yaml.safe_load(f) or {}
        return cls.from_dict(data, name=path.stem, path=str(path))

    @classmethod
    def from_dict(cls, data: dict, name: str, path: str = "") -> "Profile":
        where = path or name
        if not isinstance(data, dict) or not isinstance(data.get("nodes"), list) or not data["nodes"]:
            raise ValueError(f"profile {where}: needs a non-empty list `nodes`")
        unknown = set(data) - _PROFILE_KEYS
        if unknown:
            raise ValueError(f"profile {where}: unknown keys {sorted(unknown)} (allowed: {sorted(_PROFILE_KEYS)})")
        nodes = []
        for i, entry in enumerate(data["nodes"]):
            if isinstance(entry, str):
                entry = {"name": entry}
            if not isinstance(entry, dict) or "name" not in entry:
                raise ValueError(f"profile {where}: node #{i} needs a `name`")
            unknown = set(entry) - _NODE_KEYS
            if unknown:
                raise ValueError(f"profile {where}: node {entry['name']!r}: unknown keys {sorted(unknown)} (allowed: {sorted(_NODE_KEYS)})")
            params = entry.get("parameters") or {}
            if not isinstance(params, dict):
                raise ValueError(f"profile {where}: node {entry['name']!r}: `parameters` must be a mapping")
            args = entry.get("args") or []
            if not isinstance(args, list):
                raise ValueError(f"profile {where}: node {entry['name']!r}: `args` must be a list")
            nodes.append(
                NodeSpec(
                    name=str(entry["name"]),
                    executable=str(entry.get("executable") or ""),
                    parameters=dict(params),
                    respawn=bool(entry.get("respawn", False)),
                    respawn_delay=float(entry.get("respawn_delay", 1.0)),
                    required=bool(entry.get("required", False)),
                    args=[str(a) for a in args],
                )
            )
        names = [n.name for n in nodes]
        duplicates = sorted({n for n in names if names.count(n) > 1})
        if duplicates:
            raise ValueError(f"profile {where}: duplicate node names {duplicates}")
        sim_time = data.get("use_sim_time", "auto")
        if sim_time not in ("auto", True, False):
            raise ValueError(f"profile {where}: use_sim_time must be auto, true or false, not {sim_time!r}")
        return cls(name=name, nodes=nodes, description=str(data.get("description") or ""), use_sim_time=sim_time, path=path)

    def node(self, name: str) -> NodeSpec:
        for n in self.nodes:
            if n.name == name:
                return n
        raise KeyError(f"profile {self.name} has no node {name!r} (nodes: {[n.name for n in self.nodes]})")

    def apply_overrides(self, overrides) -> None:
        """Apply `NODE.PARAM:=VALUE` strings (VALUE is YAML: 3, 0.5, true, [1, 2], text)."""
        for text in overrides:
            node, param, value = parse_override(text)
            self.node(node).parameters[param] = value

    def node_parameters(self, spec: NodeSpec) -> dict:
        """The parameters `spec` starts with: its own, plus use_sim_time where the profile asks."""
        params = dict(spec.parameters)
        if self.use_sim_time == "auto":
            sim_in_graph = any(n.executable == SIM_EXECUTABLE for n in self.nodes)
            # sim_node publishes /clock, so it runs on wall time itself.
            if sim_in_graph and spec.executable != SIM_EXECUTABLE:
                params.setdefault("use_sim_time", True)
        elif self.use_sim_time is True and spec.executable != SIM_EXECUTABLE:
            params.setdefault("use_sim_time", True)
        return params


def parse_override(text: str) -> tuple[str, str, object]:
    """`sim_node.task:=stack_blocks` -> ("sim_node", "task", "stack_blocks"); the value is parsed as YAML."""
    key, sep, raw = text.partition(":=")
    node, dot, param = key.partition(".")
    if not sep or not dot or not node or not param:
        raise ValueError(f"bad override {text!r}: expected NODE.PARAM:=VALUE, e.g. sim_node.task:=stack_blocks")
    try:
        value = yaml.safe_load(raw) if raw.strip() else ""
    except yaml.YAMLError:
        value = raw
    return node, param, value


def shipped_profiles() -> list[str]:
    """Names of the profiles shipped in rvt_ros/profiles/."""
    folder = resources.files("rvt_ros") / "profiles"
    return sorted(p.name[: -len(".yaml")] for p in folder.iterdir() if p.name.endswith(".yaml"))


# ------------------------------------------------------------------------------ Fast DDS shared memory
SHM_DIR = Path("/dev/shm")


def _flock_owners() -> dict[tuple[int, int], int]:
    """(device, inode) -> pid for every flock on the machine, from /proc/locks."""
    owners = {}
    try:
        lines = Path("/proc/locks").read_text().splitlines()
    except OSError:
        return owners
    for line in lines:
        fields = line.split()
        if "->" in fields:  # a blocked waiter, not a holder
            continue
        try:
            pid = int(fields[4])
            major, minor, inode = fields[5].split(":")
            owners[(os.makedev(int(major, 16), int(minor, 16)), int(inode))] = pid
        except (IndexError, ValueError):
            continue
    return owners


def fastdds_shm_files(base: str) -> list[Path]:
    """All /dev/shm files of one Fast DDS shared-memory object: the object, its `_el` lock file and,
    for a port, its `sem.<base>_mutex` semaphore."""
    return [SHM_DIR / base, SHM_DIR / f"{base}_el", SHM_DIR / f"sem.{base}_mutex"]


def fastdds_shm_owners() -> dict[str, int]:
    """Fast DDS shared-memory objects in /dev/shm -> pid of the process that holds them.

    Fast DDS names a segment `fastrtps_<16 hex>` and a port `fastrtps_port<N>` (`fast_datasharing_*`
    for data sharing). Each has a `<base>_el` file that its owner keeps flock-ed while alive; that is how
    Fast DDS itself tells a zombie from a live one. Objects nobody holds map to pid 0.
    """
    owners = _flock_owners()
    result = {}
    for el in list(SHM_DIR.glob("fastrtps_*_el")) + list(SHM_DIR.glob("fast_datasharing_*_el")):
        try:
            st = el.stat()
        except OSError:
            continue
        result[el.name[: -len("_el")]] = owners.get((st.st_dev, st.st_ino), 0)
    return result


def _is_unlocked(path: Path) -> bool:
    """True when nobody holds a flock on `path` (we take and release it at once)."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        return True
    except OSError:
        return False
    finally:
        os.close(fd)  # closing drops our lock


def remove_stale_fastdds_files(bases, require_lock_file: bool = False) -> list[str]:
    """Remove the files of those Fast DDS objects (names as from fastdds_shm_owners) that no live
    process holds any more. An object another process has taken over since is kept. Returns the
    removed file names.

    Even a clean shutdown can leave a port without its `_el` (seen with Fast DDS 2.14 when two
    participants close together); with no lock file nobody listens there, so such an object counts as
    stale, unless `require_lock_file` (for objects we cannot attribute to our own children)."""
    removed = []
    for base in bases:
        el = SHM_DIR / f"{base}_el"
        if (el.exists() and not _is_unlocked(el)) or (require_lock_file and not el.exists()):
            continue
        for f in fastdds_shm_files(base):
            try:
                f.unlink()
                removed.append(f.name)
            except FileNotFoundError:
                pass
            except OSError as e:  # another user's file: report, do not fail the stop
                print(f"[launch] cannot remove {f}: {e}", file=sys.stderr)
    return removed


# ------------------------------------------------------------------------------------ child processes
try:  # resolved here, in the parent: the child between fork and exec should do as little as possible
    _prctl = ctypes.CDLL(None, use_errno=True).prctl if sys.platform.startswith("linux") else None
except (OSError, AttributeError):
    _prctl = None
_PR_SET_PDEATHSIG = 1


def _die_with_parent() -> None:
    """In the child before exec: get SIGTERM if the launcher dies without stopping us (e.g. SIGKILL).
    The setting survives exec, including the ROS wheels' re-exec of Python."""
    _prctl(_PR_SET_PDEATHSIG, int(signal.SIGTERM))


class _Child:
    """One running (or last run) process of a NodeSpec, with its output pump."""

    def __init__(self, spec: NodeSpec, command: list[str], env: dict, log_path: Path, echo):
        self.spec = spec
        self.log_path = log_path
        self.started = time.monotonic()
        self._log = open(log_path, "ab", buffering=0)
        self._log.write(f"[launch] {' '.join(command)}\n".encode())
        self.proc = subprocess.Popen(
            command,
            env=env,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            start_new_session=True,  # its own process group: a Ctrl-C in our terminal reaches only us
            preexec_fn=_die_with_parent if _prctl is not None else None,
        )
        self._pump = threading.Thread(target=self._forward, args=(echo,), name=f"pump-{spec.name}", daemon=True)
        self._pump.start()

    def _forward(self, echo) -> None:
        prefix = f"[{self.spec.name}] ".encode()
        for line in iter(self.proc.stdout.readline, b""):
            self._log.write(line)
            if echo is not None:
                echo(prefix + line)
        self.proc.stdout.close()

    @property
    def pid(self) -> int:
        return self.proc.pid

    def alive(self) -> bool:
        return self.proc.poll() is None

    def signal(self, sig: int) -> None:
        try:
            os.killpg(self.proc.pid, sig)
        except ProcessLookupError:
            pass

    @property
    def closed(self) -> bool:
        return self._log.closed

    def close(self) -> int:
        """Reap the process and close its log; returns the exit code. Idempotent."""
        code = self.proc.wait()
        if not self._log.closed:
            self._pump.join(timeout=5)
            self._log.close()
        return code


class Launcher:
    """Start the nodes of a profile, respawn them per profile, stop them all cleanly.

    Args:
        profile: shipped profile name, YAML path, dict or Profile.
        overrides: `NODE.PARAM:=VALUE` strings applied on top of the profile.
        domain_id: ROS_DOMAIN_ID for the children; default: $ROS_DOMAIN_ID, else a claimed free one.
        log_dir: where `<node>.log` and the params files go; default: a new folder under
            $RVT_ROS_LOG_DIR or /tmp/rvt_ros_launch.
        output: "screen" (also forward child output to our stdout, prefixed) or "log" (file only).
        env: base environment for the children (default os.environ).
        stop_timeout: seconds to wait after SIGINT, and again after SIGTERM, before escalating.
    Attributes after start(): domain_id, domain_claimed (True when we picked it), log_dir, env.
    """

    def __init__(
        self,
        profile,
        overrides=(),
        domain_id: int | None = None,
        log_dir: str | Path | None = None,
        output: str = "screen",
        env: dict | None = None,
        stop_timeout: float = 10.0,
    ):
        self.profile = Profile.load(profile)
        self.profile.apply_overrides(overrides)
        if output not in ("screen", "log"):
            raise ValueError(f"output must be 'screen' or 'log', not {output!r}")
        for spec in self.profile.nodes:
            try:
                found = importlib.util.find_spec(spec.module) is not None
            except ImportError:
                found = False
            if not found:
                raise ValueError(f"node {spec.name!r}: no module {spec.module} (executable {spec.executable!r})")
        self.output = output
        self.stop_timeout = stop_timeout
        self._base_env = dict(os.environ if env is None else env)
        self._requested_domain = domain_id
        self._domain_lock = None
        self.domain_id: int | None = None
        self.domain_claimed = False
        self.log_dir = Path(log_dir) if log_dir is not None else None
        self.env: dict = {}
        self._children: dict[str, _Child] = {}
        self._restarts = {n.name: 0 for n in self.profile.nodes}
        self._exit_codes: dict[str, list[int]] = {n.name: [] for n in self.profile.nodes}
        self._respawn_at: dict[str, float] = {}
        self._shm_owned: set[str] = set()
        self._shm_before: set[str] = set()
        self._lock = threading.RLock()
        self._stopping = threading.Event()
        self._hurry = threading.Event()
        self._started = threading.Event()
        self._finished = threading.Event()
        self._start_error: BaseException | None = None
        self._monitor: threading.Thread | None = None
        self._out_lock = threading.Lock()
        self.removed_shm_files: list[str] = []

    # ------------------------------------------------------------------ public API
    def start(self) -> "Launcher":
        """Start every node (in profile order) and the monitor that respawns them. Returns self.

        One monitor thread spawns, watches and stops all children: the kernel's parent-death signal
        (our safety net when the launcher itself is SIGKILLed) is tied to the thread that forked."""
        if self._monitor is not None:
            raise RuntimeError("launcher already started")
        self._pick_domain()
        if self.log_dir is None:
            root = Path(self._base_env.get("RVT_ROS_LOG_DIR", "/tmp/rvt_ros_launch"))
            self.log_dir = root / f"{time.strftime('%Y%m%d-%H%M%S')}-{self.profile.name}-{os.getpid()}"
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.env = node_env(self.domain_id, self._base_env)
        self._shm_before = set(fastdds_shm_owners())
        self._say(
            f"profile {self.profile.name}{' (' + self.profile.path + ')' if self.profile.path else ''}"
            f"{': ' + self.profile.description if self.profile.description else ''}"
        )
        self._say(
            f"ROS_DOMAIN_ID={self.domain_id} ({'claimed a free one' if self.domain_claimed else 'from the environment'}),"
            f" logs in {self.log_dir}"
        )
        self._monitor = threading.Thread(target=self._run, name="launcher-monitor", daemon=True)
        self._monitor.start()
        self._started.wait()
        if self._start_error is not None:
            self._finished.wait()
            raise self._start_error
        return self

    def stop(self) -> None:
        """Stop every node: SIGINT, then SIGTERM and SIGKILL after `stop_timeout` each; then remove
        the shared-memory files our children left. Returns when all is down. Safe to call twice."""
        self._stopping.set()
        if self._monitor is not None and self._monitor is not threading.current_thread():
            self._finished.wait()

    def hurry(self) -> None:
        """Skip the remaining grace periods of a stop (a second Ctrl-C)."""
        self._hurry.set()

    def __enter__(self) -> "Launcher":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    @property
    def nodes(self) -> list[str]:
        return [n.name for n in self.profile.nodes]

    @contextlib.contextmanager
    def joined(self):
        """While open, this process's ROS_DOMAIN_ID is the launch's, so an rclpy client made here
        (nodes.tools.ros_client) joins the launched graph; the earlier value comes back on exit."""
        saved = os.environ.get("ROS_DOMAIN_ID")
        os.environ["ROS_DOMAIN_ID"] = str(self.domain_id)
        try:
            yield self
        finally:
            if saved is None:
                os.environ.pop("ROS_DOMAIN_ID", None)
            else:
                os.environ["ROS_DOMAIN_ID"] = saved

    def pid(self, name: str) -> int | None:
        """Pid of the node's current process (None while it is down)."""
        with self._lock:
            child = self._children.get(self._check(name))
            return child.pid if child is not None and child.alive() else None

    def alive(self, name: str) -> bool:
        return self.pid(name) is not None

    def restarts(self, name: str) -> int:
        """How many times the node has been respawned."""
        return self._restarts[self._check(name)]

    def exit_codes(self, name: str) -> list[int]:
        """Exit codes of the node's past processes, oldest first (negative: killed by that signal)."""
        return list(self._exit_codes[self._check(name)])

    def log_path(self, name: str) -> Path:
        return self.log_dir / f"{self._check(name)}.log"

    def log(self, name: str) -> str:
        """Everything the node's processes have written so far (respawns append)."""
        path = self.log_path(name)
        return path.read_text(errors="replace") if path.exists() else ""

    def command(self, name: str) -> list[str]:
        """The command line that starts the node (writes its params file into log_dir)."""
        return self._command(self.profile.node(name))

    def wait(self, timeout: float | None = None) -> bool:
        """Block until the launch has stopped (stop(), a required node exited, or every node exited
        for good). Returns True when it has."""
        return self._finished.wait(timeout)

    # ------------------------------------------------------------------ internals
    def _check(self, name: str) -> str:
        if name not in self._restarts:
            raise KeyError(f"profile {self.profile.name} has no node {name!r} (nodes: {self.nodes})")
        return name

    def _say(self, text: str) -> None:
        if self.output == "screen":
            self._write(f"[launch] {text}\n".encode())

    def _write(self, data: bytes) -> None:
        with self._out_lock:
            try:
                sys.stdout.buffer.write(data)
                sys.stdout.flush()
            except (ValueError, OSError, AttributeError):
                pass

    def _pick_domain(self) -> None:
        if self._requested_domain is not None:
            self.domain_id = int(self._requested_domain)
        elif self._base_env.get("ROS_DOMAIN_ID", "").strip():
            self.domain_id = int(self._base_env["ROS_DOMAIN_ID"])
        else:
            self.domain_id, self._domain_lock = claim_domain_id()
            self.domain_claimed = True

    def _command(self, spec: NodeSpec) -> list[str]:
        params_file = self.log_dir / f"{spec.name}.params.yaml"
        # `/**` applies to the one node the process hosts, whatever its name or namespace.
        params_file.write_text(yaml.safe_dump({"/**": {"ros__parameters": self.profile.node_parameters(spec)}}))
        return [
            sys.executable, "-m", spec.module, *spec.args,
            "--ros-args", "-r", f"__node:={spec.name}", "--params-file", str(params_file),
        ]  # fmt: skip

    def _spawn(self, spec: NodeSpec) -> None:
        echo = self._write if self.output == "screen" else None
        child = _Child(spec, self._command(spec), self.env, self.log_path(spec.name), echo)
        self._children[spec.name] = child
        verb = "respawned" if self._restarts[spec.name] else "started"
        self._say(f"{verb} {spec.name:<14} pid {child.pid:<7} domain {self.domain_id}  log {child.log_path}")

    def _scan_shm(self) -> None:
        """Remember which Fast DDS shared-memory objects our children hold (they cannot tell us)."""
        pids = {c.pid for c in self._children.values()}
        for base, pid in fastdds_shm_owners().items():
            if pid in pids:
                self._shm_owned.add(base)

    def _clean_shm(self) -> list[str]:
        """Remove the stale files of our children's objects, and stale objects that appeared while we
        ran (a child killed before a scan saw its files). Sub-millisecond; called when a child dies."""
        removed = remove_stale_fastdds_files(sorted(self._shm_owned))
        appeared = sorted(set(fastdds_shm_owners()) - self._shm_before - self._shm_owned)
        removed += remove_stale_fastdds_files(appeared, require_lock_file=True)
        self.removed_shm_files += removed
        return removed

    def _run(self) -> None:
        """The monitor thread: spawn, watch (respawn), and finally stop everything."""
        try:
            with self._lock:
                for spec in self.profile.nodes:
                    self._spawn(spec)
        except BaseException as e:  # e.g. cannot write the log dir: stop what did start
            self._start_error = e
        self._started.set()
        try:
            if self._start_error is None:
                self._watch()
        finally:
            self._shutdown()
            self._finished.set()

    def _watch(self) -> None:
        """Until stop(): reap dead children, respawn those the profile says, track their shared memory.
        Returns early when a required node exits or every node is down for good."""
        while not self._stopping.is_set():
            now = time.monotonic()
            with self._lock:
                self._scan_shm()  # ~0.5 ms; every 0.1 s so that even a short-lived child is seen
                for name, child in list(self._children.items()):
                    if child.alive() or name in self._respawn_at:
                        continue
                    code = child.close()
                    self._exit_codes[name].append(code)
                    how = f"killed by {signal.Signals(-code).name}" if code < 0 else f"exited with code {code}"
                    spec = child.spec
                    self._clean_shm()
                    if spec.respawn:
                        self._say(f"{name} (pid {child.pid}) {how}; respawning in {spec.respawn_delay:g} s")
                        self._respawn_at[name] = now + spec.respawn_delay
                        continue
                    self._say(f"{name} (pid {child.pid}) {how}")
                    self._respawn_at[name] = float("inf")  # down for good
                    if spec.required:
                        self._say(f"{name} is required: stopping the launch")
                        return
                for name, at in list(self._respawn_at.items()):
                    if at <= now:
                        del self._respawn_at[name]
                        self._restarts[name] += 1
                        self._spawn(self.profile.node(name))
                if sum(t == float("inf") for t in self._respawn_at.values()) == len(self.profile.nodes):
                    self._say("every node has exited")
                    return
            self._stopping.wait(0.1)

    def _shutdown(self) -> None:
        with self._lock:
            children = list(self._children.values())
            self._scan_shm()
            for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
                running = [c for c in children if c.alive()]
                if not running:
                    break
                if sig != signal.SIGINT:
                    self._say(f"{', '.join(c.spec.name for c in running)} still running: sending {sig.name}")
                for c in running:
                    c.signal(sig)
                deadline = time.monotonic() + self.stop_timeout
                while any(c.alive() for c in running) and time.monotonic() < deadline:
                    if self._hurry.is_set() and sig != signal.SIGKILL:
                        break
                    time.sleep(0.05)
            for c in children:
                if not c.closed:  # not yet reaped by the monitor
                    self._exit_codes[c.spec.name].append(c.close())
            removed = self._clean_shm()
            if removed:
                self._say(f"removed {len(removed)} stale Fast DDS shared-memory files from {SHM_DIR}")
            if self._domain_lock is not None:
                self._domain_lock.close()
                self._domain_lock = None


# ------------------------------------------------------------------------------------------------ CLI
def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="rvt-ros launch",
        description="Start the nodes of a launch profile; Ctrl-C or SIGTERM stops them all.",
        epilog="example: rvt-ros launch sim_cameras sim_node.task:=stack_blocks camera_node.rate_hz:=10.0",
    )
    parser.add_argument("profile", nargs="?", help="shipped profile name or YAML path")
    parser.add_argument("overrides", nargs="*", metavar="NODE.PARAM:=VALUE", help="parameter overrides (VALUE is YAML)")
    parser.add_argument("--list", action="store_true", help="list the shipped profiles and exit")
    parser.add_argument("--print", dest="dry_run", action="store_true", help="print the node commands and exit")
    parser.add_argument("--log-dir", help="folder for node logs (default: a new one under /tmp/rvt_ros_launch)")
    parser.add_argument("--domain", type=int, help="ROS_DOMAIN_ID (default: $ROS_DOMAIN_ID, else a free one)")
    parser.add_argument("--quiet", action="store_true", help="do not forward node output (logs only)")
    parser.add_argument("--stop-timeout", type=float, default=10.0, help="seconds per stop signal (default 10)")
    args = parser.parse_intermixed_args(argv)

    if args.list or not args.profile:
        for name in shipped_profiles():
            print(f"{name:<20} {Profile.load(name).description}")
        return 0 if args.list else 2
    try:
        launcher = Launcher(
            args.profile, args.overrides, domain_id=args.domain, log_dir=args.log_dir,
            output="log" if args.quiet else "screen", stop_timeout=args.stop_timeout,
        )  # fmt: skip
    except (ValueError, KeyError) as e:
        print(f"rvt-ros launch: {e}", file=sys.stderr)
        return 2
    if args.dry_run:
        launcher.log_dir = Path(args.log_dir or "/tmp/rvt_ros_launch/print")
        launcher.log_dir.mkdir(parents=True, exist_ok=True)
        for name in launcher.nodes:
            print(" ".join(launcher.command(name)))
        return 0

    stop = threading.Event()

    def on_signal(*_):
        if stop.is_set():  # a second Ctrl-C: no more grace periods
            launcher.hurry()
        stop.set()

    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, on_signal)
    launcher.start()
    if args.quiet:
        for name in launcher.nodes:
            print(f"[launch] {name:<14} pid {launcher.pid(name)}  domain {launcher.domain_id}  log {launcher.log_path(name)}")
        sys.stdout.flush()
    while not stop.is_set() and not launcher.wait(0.2):
        pass
    if stop.is_set():
        print("[launch] stopping", flush=True)
    launcher.stop()
    return 0


if __name__ == "__main__":
    sys.exit(main())
