"""Launch profiles: the YAML of a graph's nodes (rvt_ros.ros.launcher describes it), parsed and
checked into NodeSpecs, with NODE.PARAM:=VALUE overrides; the shipped ones are rvt_ros/profiles/."""
from __future__ import annotations

import dataclasses
from importlib import resources
from pathlib import Path

import yaml

from rvt_ros.core.environments import ENVIRONMENTS

#: The simulated worlds: they publish /clock, so they run on wall time and the rest on theirs.
SIM_EXECUTABLES = ("sim_node", "maniskill_node")
_NODE_KEYS = {"name", "executable", "parameters", "respawn", "respawn_delay", "required", "args", "active", "environment"}
_PROFILE_KEYS = {"description", "use_sim_time", "nodes"}


@dataclasses.dataclass
class NodeSpec:
    """One node of a profile (rvt_ros.ros.launcher describes the YAML keys)."""

    name: str
    executable: str = ""
    parameters: dict = dataclasses.field(default_factory=dict)
    respawn: bool = False
    respawn_delay: float = 1.0
    required: bool = False
    args: list = dataclasses.field(default_factory=list)
    active: bool = True  # a managed node: active at start and after a respawn; false: configured, inactive
    environment: str = ""  # "": this Python; else one of rvt_ros.core.environments.ENVIRONMENTS (maniskill_node: maniskill)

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
            if entry.get("environment") and entry["environment"] not in ENVIRONMENTS:
                raise ValueError(f"profile {where}: node {entry['name']!r}: unknown environment {entry['environment']!r} (known: {list(ENVIRONMENTS)})")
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
                    active=bool(entry.get("active", True)),
                    environment=str(entry.get("environment") or ""),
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
        """The parameters `spec` starts with: its own, plus use_sim_time where the profile asks, and
        autostart false for a managed node the profile holds inactive (ros.nodes.managed)."""
        params = dict(spec.parameters)
        if not spec.active:
            params.setdefault("autostart", False)
        if self.use_sim_time == "auto":
            sim_in_graph = any(n.executable in SIM_EXECUTABLES for n in self.nodes)
            if sim_in_graph and spec.executable not in SIM_EXECUTABLES:
                params.setdefault("use_sim_time", True)
        elif self.use_sim_time is True and spec.executable not in SIM_EXECUTABLES:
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
