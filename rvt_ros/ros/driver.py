"""Drive a launched policy graph from a client: wait until it is up, put the sim on a scene, send a
command and follow the episode on /rvt/status to its end. `rvt-ros demo`, `rvt-ros eval --ros` and
`rvt-ros bench decision` drive the graph with it.

    with ros_client("eval") as (node, executor):
        graph = PolicyGraph(node, executor)
        graph.wait_ready(300.0)                                  # raises GraphNotReady
        episode = graph.reset_scene("turn_tap", 1, 100001)       # /sim/episode of the new scene
        mark = graph.send(episode["description"])
        final = graph.follow(mark, timeout_s=900.0)              # the final /rvt/status, or None
        graph.actions_since(mark)                                # the /rvt/action dicts of it
"""
from __future__ import annotations

import json
import time

from rcl_interfaces.srv import SetParameters
from rclpy.parameter import Parameter
from std_msgs.msg import String
from std_srvs.srv import Trigger

from rvt_ros.core import schemas, topics
from rvt_ros.episode.loop import FINAL_STATES
from rvt_ros.ros import tools
from rvt_ros.ros.qos import latched, reliable


class GraphNotReady(RuntimeError):
    """The graph did not come up, or the policy cannot act; the message says which and why."""


def ends_episode(status: dict, command: str | None) -> bool:
    """Whether `status` (a /rvt/status after `command` went out) ends what the command started: a
    final state of that command, the policy unable to act ("error"), or the command rejected."""
    if status["state"] == "error":
        return True
    if status["state"] in FINAL_STATES:
        return command is None or status["command"] == command
    return status["reason"].startswith("rejected command") and (command is None or repr(command) in status["reason"])


class PolicyGraph:
    """A client's view of the graph: every /rvt/status (parsed), /rvt/action and /sim/episode since
    it joined, and the /rvt/command publisher. Spins `executor` itself (one thread), or, with
    spun_elsewhere, only waits while another thread spins it (the demo's)."""

    def __init__(self, node, executor, history: int = 200, spun_elsewhere: bool = False):
        self.node, self.executor, self.spun_elsewhere = node, executor, spun_elsewhere
        self.statuses: list[dict] = []
        self.actions: list[dict] = []
        self.episodes: list[dict] = []
        node.create_subscription(String, topics.POLICY_STATUS, lambda m: self.statuses.append(schemas.parse("policy_status", m.data)),
                                 latched(history))
        node.create_subscription(String, topics.ACTION, lambda m: self.actions.append(json.loads(m.data)), reliable(50))
        node.create_subscription(String, topics.EPISODE, lambda m: self.episodes.append(json.loads(m.data)), latched(10))
        self.pub = node.create_publisher(String, topics.COMMAND, reliable(50))
        self.stop_client = node.create_client(Trigger, topics.POLICY_STOP)
        self.matched = tools.AllSubscribersMatched(node, self.pub)

    @property
    def last_status(self) -> dict | None:
        return self.statuses[-1] if self.statuses else None

    @property
    def episode(self) -> dict | None:
        """The newest /sim/episode."""
        return self.episodes[-1] if self.episodes else None

    def spin_until(self, predicate, timeout_s: float | None, on_poll=None) -> bool:
        """Until predicate() (True) or timeout_s wall (False); on_poll() runs at every poll and ends
        the wait (False) when it returns True."""
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        while not predicate():
            if deadline is not None and time.monotonic() >= deadline:
                return False
            if self.spun_elsewhere:
                time.sleep(0.05)
            else:
                self.executor.spin_once(timeout_sec=0.05)
            if on_poll is not None and on_poll():
                return predicate()
        return True

    def wait_ready(self, timeout_s: float, also: dict | None = None, on_poll=None) -> None:
        """Until the policy is idle, the sim has announced its episode, every subscriber of
        /rvt/command has matched and every predicate in `also` ({what: predicate}) holds. Raises
        GraphNotReady at once when the policy reports "error" (it cannot act), or with what is missing
        after timeout_s. on_poll() runs at every poll; it may raise."""
        conditions = {f"{topics.POLICY_STATUS} idle and active": lambda: (self.last_status or {}).get("state") == "idle"
                      and (self.last_status or {}).get("lifecycle", "active") == "active",
                      topics.EPISODE: lambda: bool(self.episodes),
                      f"every {topics.COMMAND} subscriber matched": self.matched, **(also or {})}

        def cannot_act() -> bool:
            st = self.last_status
            if st is not None and st["state"] == "error":
                raise GraphNotReady(f"policy_node cannot act: {st['reason']}")
            if on_poll is not None:
                on_poll()
            return False
        if not self.spin_until(lambda: all(ok() for ok in conditions.values()), timeout_s, on_poll=cannot_act):
            missing = [what for what, ok in conditions.items() if not ok()]
            raise GraphNotReady(f"the policy graph did not come up within {timeout_s:.0f} s (missing {', '.join(missing)}); "
                                f"last {topics.POLICY_STATUS}: {self.last_status or 'none'}")

    def reset_scene(self, task: str, variation: int, seed: int, timeout_s: float = 60.0) -> dict:
        """Set sim_node's task/variation/seed, call /sim/reset, wait for the new scene's /sim/episode
        and for the policy to be idle on it. Returns that episode dict. Raises RuntimeError."""
        last_start = max((float(e.get("start_stamp", e["stamp"])) for e in self.episodes), default=-1.0)
        req = SetParameters.Request(parameters=[Parameter("task", value=task).to_parameter_msg(),
                                                Parameter("variation", value=int(variation)).to_parameter_msg(),
                                                Parameter("seed", value=int(seed)).to_parameter_msg()])
        ans = tools._call(self.node, self.executor, SetParameters, "/sim_node/set_parameters", req, 30.0, tools.RESEND_S)
        if ans is None or not all(r.successful for r in ans.results):
            raise RuntimeError(f"sim_node refused task/variation/seed {task}/{variation}/{seed}")
        ans = tools._call(self.node, self.executor, Trigger, topics.SIM_RESET, Trigger.Request(), timeout_s)
        if ans is None or not ans.success:
            raise RuntimeError(f"{topics.SIM_RESET} failed: {getattr(ans, 'message', 'no answer')}")

        def fresh() -> dict | None:  # sim_node's startup episode may have the same key: only a later start counts
            return next((e for e in reversed(self.episodes) if (e["task"], e["variation"], e["seed"]) == (task, variation, seed)
                         and float(e.get("start_stamp", 0)) > last_start), None)
        if not self.spin_until(lambda: fresh() is not None, timeout_s):
            raise RuntimeError(f"no {topics.EPISODE} for {task}/{variation}/{seed} after {topics.SIM_RESET}")
        episode = fresh()
        start = float(episode.get("start_stamp", episode["stamp"]))

        def idle_on_it() -> bool:  # the policy has heard of the reset before it takes a command
            st = self.last_status
            return st is not None and st.get("episode_start_stamp") == start and st["state"] == "idle"
        if not self.spin_until(idle_on_it, timeout_s):
            raise RuntimeError(f"policy_node did not report the reset's episode: {self.last_status or 'no /rvt/status'}")
        return episode

    def send(self, command: str) -> tuple[int, int]:
        """Publish `command`; returns the mark (statuses, actions seen so far) that follow() reads from."""
        mark = (len(self.statuses), len(self.actions))
        self.pub.publish(String(data=command))
        return mark

    def final(self, mark: tuple[int, int], command: str | None = None) -> dict | None:
        """The status after `mark` that ends the episode `command` started (ends_episode), or None
        yet. A rejection comes back with state "error", the policy's own state left in "policy_state"."""
        status = next((s for s in self.statuses[mark[0]:] if ends_episode(s, command)), None)
        if status is not None and status["state"] not in (*FINAL_STATES, "error"):
            status = {**status, "state": "error", "policy_state": status["state"]}
        return status

    def actions_since(self, mark: tuple[int, int], command: str | None = None) -> list[dict]:
        return [a for a in self.actions[mark[1]:] if command is None or a.get("command") == command]

    def statuses_since(self, mark: tuple[int, int]) -> list[dict]:
        return self.statuses[mark[0]:]

    def started(self, mark: tuple[int, int], command: str) -> bool:
        """Whether the policy has taken `command` (a status of it past idle) since `mark`."""
        return any(s["command"] == command and s["state"] not in ("idle", "error") for s in self.statuses_since(mark))

    def follow(self, mark: tuple[int, int], timeout_s: float, command: str | None = None, on_poll=None) -> dict | None:
        """Wait until the episode after `mark` ends (final()); on_poll() runs at every poll (it may
        call stop()) and ends the wait early when it returns True. Returns the final status, or None
        after timeout_s (wall) or an early end."""
        self.spin_until(lambda: self.final(mark, command) is not None, timeout_s, on_poll=on_poll)
        return self.final(mark, command)

    def stop(self) -> None:
        """Ask the policy to stop its episode (/rvt/stop), without waiting for the answer."""
        self.stop_client.call_async(Trigger.Request())
