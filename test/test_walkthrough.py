"""README's "Record demonstrations" (docs/training.md in full) walked through as a user types it,
in real processes: `rvt-ros launch expert_demo`, `rvt-ros record` beside it (started before and after the graph), two
episodes each started with `rvt-ros say` (a reset and a new seed between them), Ctrl-C on the
recorder, `rvt-ros bag info` on the glob of its bags, and a few training steps on them.

Every `say` is a new participant whose publisher the expert and the recorder match one at a time,
so each is a trial of the race in which one of them missed the command."""
from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import Rec, wait_for

TASK, COMMAND = "push_buttons", "push the red button"


def rvt_ros(*args, env, timeout=120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "rvt_ros.cli", *map(str, args)], env=env, capture_output=True,
                          text=True, timeout=timeout)


class Background:
    """`rvt-ros ARGS` running in its own session, its output in a log file."""

    def __init__(self, log: Path, env, *args):
        self.log_path = log
        self._log = open(log, "w")
        self.proc = subprocess.Popen([sys.executable, "-m", "rvt_ros.cli", *map(str, args)], env=env, stdout=self._log,
                                     stderr=subprocess.STDOUT, start_new_session=True)

    def log(self) -> str:
        return self.log_path.read_text()

    def interrupt(self, timeout: float = 60.0) -> int:
        """Ctrl-C, as a terminal sends it; the exit code (SIGKILL after `timeout`, then -9)."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._log.close()
        return self.proc.returncode


def say_and_finish(env, statuses: Rec, launch: Background, recorder: Background) -> None:
    n = len(statuses.all())
    out = rvt_ros("say", COMMAND, env=env)
    assert out.returncode == 0, out.stderr
    # the expert and the recorder: both received it, whichever matched the new publisher first
    assert out.stdout.strip() == f"sent '{COMMAND}' on /rvt/command: received by 2 subscriber(s)", out.stdout
    wait_for(lambda: any(s["state"] == "executing" for s in statuses.all()[n:]), 60,
             what=f"the expert acting on the command\n{launch.log()}\n{recorder.log()}")
    wait_for(lambda: any(s["state"] in ("succeeded", "failed", "stopped") for s in statuses.all()[n:]), 120,
             what="the end of the episode")
    assert statuses.last()["state"] == "succeeded", statuses.last()


@pytest.mark.ci
@pytest.mark.timeout(420)
@pytest.mark.parametrize("recorder_first", [True, False], ids=["recorder-first", "expert-first"])
def test_record_walkthrough(recorder_first, ros_env, ros_client, tmp_path):
    from std_msgs.msg import String

    from rvt_ros.ros.qos import latched

    statuses = Rec(ros_client, String, "/rvt/status", latched(50), parse=lambda m: json.loads(m.data))
    recording = Rec(ros_client, String, "/recorder/status", latched(1), parse=lambda m: json.loads(m.data))
    bags = tmp_path / "bags" / TASK
    start_launch = lambda: Background(tmp_path / "launch.log", ros_env, "launch", "expert_demo",  # noqa: E731
                                      f"sim_node.task:={TASK}", "sim_node.variation:=0", "sim_node.seed:=0")
    start_recorder = lambda: Background(tmp_path / "record.log", ros_env, "record", "-o", bags, "--use-sim-time")  # noqa: E731
    if recorder_first:
        recorder = start_recorder()
        launch = start_launch()
    else:
        launch = start_launch()
        recorder = start_recorder()
    try:
        # what a user waits for: the expert idle, the recorder's "recording bags/push_buttons/..."
        wait_for(lambda: (statuses.last() or {}).get("state") == "idle", 120, what=f"the expert idle\n{launch.log()}")
        wait_for(lambda: (recording.last() or {}).get("state") == "recording", 60, what=f"the recorder's bag\n{recorder.log()}")
        say_and_finish(ros_env, statuses, launch, recorder)
        # next episode: a new scene, a new bag
        first_start = statuses.last()["episode_start_stamp"]
        assert rvt_ros("param", "sim_node", "seed", 1, env=ros_env).returncode == 0
        assert rvt_ros("reset", env=ros_env).returncode == 0
        wait_for(lambda: statuses.last()["state"] == "idle" and statuses.last()["episode_start_stamp"] != first_start, 60,
                 what="the expert idle on the new scene")
        say_and_finish(ros_env, statuses, launch, recorder)
        time.sleep(1.0)  # the last executor status and frames into the bag
    finally:
        rec_code = recorder.interrupt()
        launch_code = launch.interrupt()
    record_log = recorder.log()
    assert rec_code == 0, record_log
    assert "Warning" not in record_log and "Traceback" not in record_log, record_log
    assert launch_code == 0, launch.log()

    # `rvt-ros bag info bags/push_buttons/*`
    found = sorted(bags.iterdir())
    assert [p.name.split("_t")[0] for p in found] == [f"{TASK}_v0_s0", f"{TASK}_v0_s1"], found
    out = rvt_ros("bag", "info", *found, env=ros_env)
    assert out.returncode == 0, out.stderr
    assert "total: 2 bag(s) readable, 0 not" in out.stdout and "2 episode(s), 2 succeeded" in out.stdout
    summaries = json.loads(rvt_ros("bag", "info", "--json", *found, env=ros_env).stdout)
    for s in summaries:
        assert s["topics"]["/rvt/command"]["count"] == 1, s["bag"]  # the command is in each bag, once
        assert s["topics"]["/rvt/action"]["count"] >= 1 and s["success"], s["bag"]

    if recorder_first:  # a few training steps on the two bags (once: the bags are alike in both orders)
        out = rvt_ros("train", "--data", bags, "--config", "cpu", "--steps", 2, "--batch-size", 2, "--threads", 1,
                      "--eval-every", 100, "--checkpoint-every", 100, "--out", tmp_path / "run", env=ros_env, timeout=300)
        assert out.returncode == 0, out.stdout + out.stderr
        assert "warning: all 2 episodes are trained on and no held-out error will be reported" in out.stdout
        assert (tmp_path / "run" / "checkpoint" / "model.safetensors").exists()
