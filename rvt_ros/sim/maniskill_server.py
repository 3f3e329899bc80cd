"""The child process of rvt_ros.sim.maniskill_process.ManiSkillProcess, in the ManiSkill environment:
`python -m rvt_ros.sim.maniskill_server` answers pickled requests (method, args) on stdin with
pickled (ok, value) on stdout: the ManiSkillWorld's methods, its controllers', and the planner's."""
from __future__ import annotations

import os
import pickle
import sys

from rvt_ros.sim.maniskill import ManiSkillWorld
from rvt_ros.sim.maniskill_planner import planned_motion


def serve() -> None:
    """The loop of the child that rvt_ros.sim.maniskill_process.ManiSkillProcess starts: answer its
    pickled requests (method, args) on stdin with pickled (ok, value) on stdout until `close`."""
    requests, answers = sys.stdin.buffer, os.fdopen(os.dup(sys.stdout.fileno()), "wb")
    os.dup2(sys.stderr.fileno(), sys.stdout.fileno())  # whatever prints goes to stderr, not into the answers
    world = None
    while True:
        try:
            method, args = pickle.load(requests)
        except EOFError:
            break
        try:
            if method == "build":
                world = ManiSkillWorld(*args)
                value = None
            elif method in ("submit", "sample"):
                controller = world.arm if args[0] == "arm" else world.hand
                value = controller.submit(*args[1], **{"now_s": world.time_s, **args[2]}) if method == "submit" else controller.sample(args[1])
            elif method == "step":
                world.step(*args)
                value = world.time_s
            elif method == "close":
                world.close()
                value = None
            elif method == "planned_motion":
                value = planned_motion(*args)
            else:  # reset, snapshot, frames, episode, success
                value = getattr(world, method)(*args)
            pickle.dump((True, value), answers)
        except ValueError as e:  # a refused trajectory (TrajectoryError), an unknown task: the caller's to handle
            pickle.dump((False, e), answers)
        except Exception as e:  # noqa: BLE001 - every failure goes back to the caller, who raises it
            pickle.dump((False, f"{type(e).__name__}: {e}"), answers)
        answers.flush()
        if method == "close":
            break


if __name__ == "__main__":
    serve()
