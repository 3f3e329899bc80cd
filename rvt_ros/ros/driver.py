"""Drive a launched policy graph from a client: wait until it is up, put the sim on a scene, send a
command and follow the episode on /rvt/status to its end. `rvt-ros eval --ros` and `rvt-ros bench
decision` drive the graph with it.

    with ros_client("eval") as (node, executor):
        graph = PolicyGraph(node, executor)
        graph.wait_ready(300.0)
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


class PolicyGraph:
    """A client's view of the graph: every /rvt/status (parsed), /rvt/action and /sim/episode since
    it joined, and the /rvt/command publisher. Spins `executor` itself (one thread)."""

    def __init__(self, node, executor, history: int = 200):
        self.node, self.executor = node, executor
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

    def spin_until(self, predicate, timeout_s: float | None) -> bool:
        return tools.spin_until(self.executor, predicate, timeout_s)

    def wait_ready(self, timeout_s: float) -> None:
        """Until the policy reports a state other than error, the sim has announced its episode, and
        every subscriber of /rvt/command has matched. Raises RuntimeError with the last status."""
        def ready() -> bool:
            st = self.last_status
            return st is not None and st["state"] != "error" and bool(self.episodes) and self.matched()
        if not self.spin_until(ready, timeout_s):
            raise RuntimeError(f"the policy graph did not come up within {timeout_s:.0f} s: {self.last_status or 'no /rvt/status'}")

    def reset_scene(self, task: str, variation: int, seed: int, timeout_s: float = 60.0) -> dict:
        """Set sim_node's task/variation/seed, call /sim/reset, wait for the new scene's /sim/episode
        and for the policy to be idle on it. Returns that episode dict. Raises RuntimeError."""
        last_start = max((float(e.get("start_stamp", e["stamp"])) for e in self.episodes), default=-1.0)
        req = SetParameters.Request(parameters=[Parameter("task", value=task).to_parameter_msg(),
                                                Parameter("variation", value=int(variation)).to_parameter_msg(),
                                                Parameter("seed", value=int(seed)).to_parameter_msg()])
        ans = tools._call(self.node, self.executor, SetParameters, "/sim_node/set_parameters", req, 30.0)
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
        """The first final /rvt/status after `mark` (for `command`, when given), or None yet."""
        return next((s for s in self.statuses[mark[0]:] if s["state"] in FINAL_STATES and (command is None or s["command"] == command)),
                    None)

    def actions_since(self, mark: tuple[int, int], command: str | None = None) -> list[dict]:
        return [a for a in self.actions[mark[1]:] if command is None or a.get("command") == command]

    def statuses_since(self, mark: tuple[int, int]) -> list[dict]:
        return self.statuses[mark[0]:]

    def follow(self, mark: tuple[int, int], timeout_s: float, command: str | None = None, on_poll=None) -> dict | None:
        """Spin until the episode after `mark` ends; on_poll() runs at every spin (it may call stop()).
        Returns the final status, or None after timeout_s (wall)."""
        deadline = time.monotonic() + timeout_s
        while self.final(mark, command) is None and time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.05)
            if on_poll is not None:
                on_poll()
        return self.final(mark, command)

    def stop(self) -> None:
        """Ask the policy to stop its episode (/rvt/stop), without waiting for the answer."""
        self.stop_client.call_async(Trigger.Request())
