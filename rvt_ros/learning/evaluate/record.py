"""EpisodeRecord: one evaluated episode, in process or through the node graph alike, and its one
serialization (the records of eval.json)."""
from __future__ import annotations

from dataclasses import asdict, dataclass, fields

#: Fields only an in-process episode knows (the simulator is in this process); a ROS episode's JSON
#: leaves them out.
IN_PROCESS_ONLY = ("keyframes", "object_joints", "sim_s", "decision_latency_s")


@dataclass
class EpisodeRecord:
    """task, variation, seed, repeat: the scene; mode: "inprocess" | "ros"; command: the words sent;
    acted_on: the words the policy got in their place (its nearest trained command, or the same);
    success and reason: how it ended ("max_steps: ..." when the cap stopped it); steps: keyframes
    decided; first_action: position, quaternion, flags and observation_stamp of the first one;
    wall_s: wall time. In process also: keyframes (each step in short), object_joints (where the
    props ended, "<body>/<joint>": m or rad), sim_s, decision_latency_s (mean, s)."""

    task: str
    variation: int
    seed: int
    repeat: int
    mode: str
    command: str
    success: bool
    reason: str
    steps: int
    first_action: dict | None
    wall_s: float
    keyframes: list | None = None
    object_joints: dict | None = None
    sim_s: float | None = None
    decision_latency_s: float | None = None
    acted_on: str | None = None

    @property
    def outcome(self) -> str:
        return "succeeded" if self.success else "failed"

    def to_dict(self) -> dict:
        """The eval.json form: the fields in order with `outcome` after `success`; the in-process-only
        fields only for an in-process episode."""
        d = {}
        for k, v in asdict(self).items():
            if k in IN_PROCESS_ONLY and self.mode != "inprocess":
                continue
            d[k] = v
            if k == "success":
                d["outcome"] = self.outcome
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "EpisodeRecord":
        names = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in d.items() if k in names})
