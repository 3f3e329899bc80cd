"""What a frame set and a control step cost in ManiSkill's world (rvt_ros.sim.maniskill), per task:
what recording (rvt_ros.learning.maniskill_demos) and evaluation there spend their time on.
Runs in the ManiSkill environment:

    .venv-maniskill/bin/python -m rvt_ros.benchmarks.probes.maniskill_world [--tasks T ...] [--draw-every-link] [--out world.json]

Per task: the rendered triangles, the median wall time of a frame set (every camera, 128 px) and of
a control step (1 / CONTROL_HZ s) while the arm follows a short joint motion. --draw-every-link
draws the robot's UNRENDERED_LINKS too; LP_NUM_THREADS in the environment overrides RENDER_THREADS.
"""
from __future__ import annotations

import argparse
import os
import time

import numpy as np

from rvt_ros.core import franka
from rvt_ros.report import print_table, write_json
from rvt_ros.sim.maniskill import RENDER_THREADS, TASKS, UNRENDERED_LINKS, ManiSkillWorld


def triangles(world: ManiSkillWorld) -> int:
    import sapien  # lazy: the ManiSkill environment only

    count = 0
    for entity in world.env.scene.sub_scenes[0].entities:
        body = entity.find_component_by_type(sapien.render.RenderBodyComponent)
        for shape in body.render_shapes if body is not None else ():
            count += sum(len(part.get_triangles()) for part in getattr(shape, "parts", ()))
    return count


def measure(task: str, seed: int, repeats: int, unrendered_links: tuple) -> dict:
    world = ManiSkillWorld(task, seed, unrendered_links=unrendered_links)
    try:
        q = world.snapshot().joint_position[:7]
        goal = np.clip(q + 0.2, franka.Q_MIN, franka.Q_MAX)  # the arm in view moves
        world.arm.submit(list(franka.ARM_JOINTS), [1.0], [goal], now_s=world.time_s)
        frames, steps = [], []
        for _ in range(repeats):
            t0 = time.perf_counter()
            world.step()
            steps.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            world.frames()
            frames.append(time.perf_counter() - t0)
        return {"task": task, "triangles": triangles(world), "frame_set_ms": round(1000 * float(np.median(frames)), 1),
                "step_ms": round(1000 * float(np.median(steps)), 2)}
    finally:
        world.close()


def main(argv=None) -> list[dict]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tasks", nargs="+", default=list(TASKS), choices=list(TASKS))
    ap.add_argument("--seed", type=int, default=0, help="the scene (train range: nothing is reported from it)")
    ap.add_argument("--repeats", type=int, default=20, help="frame sets and steps per task")
    ap.add_argument("--draw-every-link", action="store_true", help=f"draw {' '.join(UNRENDERED_LINKS)} too")
    ap.add_argument("--out", default=None, help="JSON file")
    args = ap.parse_args(argv)
    unrendered = () if args.draw_every_link else UNRENDERED_LINKS
    rows = [measure(task, args.seed, args.repeats, unrendered) for task in args.tasks]
    threads = os.environ.get("LP_NUM_THREADS", RENDER_THREADS)
    print_table(f"ManiSkill's world (LP_NUM_THREADS={threads}, unrendered links: {list(unrendered)})", rows)
    if args.out:
        write_json(args.out, "maniskill_world", rows, render_threads=threads, unrendered_links=list(unrendered))
    return rows


if __name__ == "__main__":
    main()
