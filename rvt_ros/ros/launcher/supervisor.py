"""The Launcher: each node of a profile as a child process in its own process group, with its log,
respawn, clean stop (SIGINT, SIGTERM, SIGKILL) and death with the parent (PR_SET_PDEATHSIG)."""
from __future__ import annotations

import contextlib
import importlib.util
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import yaml

from rvt_ros.core.environments import environment_env, environment_python
from rvt_ros.core.processes import CAN_DIE_WITH_PARENT, die_with_parent
from rvt_ros.ros.env import claim_domain_id, node_env
from rvt_ros.ros.launcher.fastdds import SHM_DIR, fastdds_shm_owners, remove_stale_fastdds_files
from rvt_ros.ros.launcher.profiles import NodeSpec, Profile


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
            preexec_fn=die_with_parent if CAN_DIE_WITH_PARENT else None,  # in the child before exec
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
            if spec.environment:
                environment_python(spec.environment)  # installed, or a ValueError that says how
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
        (rvt_ros.ros.tools.ros_client) joins the launched graph; the earlier value comes back on exit."""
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
        spec = self.profile.node(name)
        return self._command(spec, self._python(spec))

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

    @staticmethod
    def _python(spec: NodeSpec) -> str:
        """The interpreter the node runs in: its environment's, else the launcher's own."""
        return environment_python(spec.environment) if spec.environment else sys.executable

    def _command(self, spec: NodeSpec, python: str) -> list[str]:
        params_file = self.log_dir / f"{spec.name}.params.yaml"
        # `/**` applies to the one node the process hosts, whatever its name or namespace.
        params_file.write_text(yaml.safe_dump({"/**": {"ros__parameters": self.profile.node_parameters(spec)}}))
        return [
            python, "-m", spec.module, *spec.args,
            "--ros-args", "-r", f"__node:={spec.name}", "--params-file", str(params_file),
        ]  # fmt: skip

    def _spawn(self, spec: NodeSpec) -> None:
        echo = self._write if self.output == "screen" else None
        python = self._python(spec)
        env = environment_env(self.env, python) if spec.environment else self.env
        child = _Child(spec, self._command(spec, python), env, self.log_path(spec.name), echo)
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
