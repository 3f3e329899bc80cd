"""How much of a task's failure lies in its first decisions: the scripted expert plays the first K
keyframes, then the policy takes over for the rest of the episode.

    python -m rvt_ros.benchmarks.probes.expert_first --checkpoint checkpoints/rvt_suite_cpu --task slide_block_to_target \
        --episodes 25 --seeds 100000 --expert-keyframes 1 --out /tmp/expert_first_slide_k1.json

The scenes are those `rvt-ros eval` runs for these seeds (variation by EvalConfig.variation_for),
the step cap is the evaluation's (25 keyframes, the expert's included), and each episode runs as
an eval worker's does (one torch thread, the shared EpisodeRunner). K = 0 is the plain policy.
Why: an evaluation says a task fails; this says whether a correct start would have saved it, e.g.
slide_block_to_target, whose first keyframe alone picks the target (docs/experiments/E004).
Prints the success per K and writes the episodes (who decided each keyframe, how it ended) as JSON.
"""
from __future__ import annotations

import argparse
from pathlib import Path

import torch
from tqdm import tqdm

from rvt_ros.episode.deciders import AgentDecider, ExpertDecider
from rvt_ros.episode.sim_env import make_env
from rvt_ros.learning import evaluate as ev
from rvt_ros.report import write_result


class ExpertFirst:
    """A Decider: ExpertDecider for steps < expert_keyframes, then the policy's AgentDecider."""

    source = "expert_first"

    def __init__(self, agent, expert_keyframes: int):
        self.policy, self.expert, self.expert_keyframes = AgentDecider(agent), ExpertDecider(), int(expert_keyframes)

    @property
    def proprio(self):  # the checkpoint's step encoding, also during the expert's steps
        return self.policy.proprio

    def reset(self, command: str) -> None:
        self.expert.reset(command)
        self.policy.reset(command)

    def decide(self, obs, command, proprio, step):
        decider = self.expert if step < self.expert_keyframes else self.policy
        return decider.decide(obs, command, proprio, step)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", required=True)
    ap.add_argument("--test-time-shifts", type=int, default=None, help="copies of the scene per decision (default: the checkpoint's)")
    ap.add_argument("--task", required=True)
    ap.add_argument("--episodes", type=int, default=25)
    ap.add_argument("--seeds", type=int, default=100000, help="first seed (as rvt-ros eval's --seeds)")
    ap.add_argument("--expert-keyframes", type=int, nargs="+", default=[0, 1], help="K values to compare")
    ap.add_argument("--out", type=Path, default=None, help="write the episodes here (JSON)")
    args = ap.parse_args(argv)

    torch.set_num_threads(1)  # as an eval worker
    config = ev.EvalConfig(checkpoint=args.checkpoint, tasks=[args.task], baselines="none", test_time_shifts=args.test_time_shifts)
    agent, ckpt_config, _ = ev.load_agent(config)
    seeds = range(args.seeds, args.seeds + args.episodes)
    env = make_env(args.task, config.variation_for(args.task, seeds[0]), seeds[0], ev.env_config(config, ckpt_config))
    episodes = []
    try:
        for k in args.expert_keyframes:
            for seed in tqdm(seeds, desc=f"{args.task}, expert keyframes {k}"):
                record = ev.run_policy_episode(env, agent, config, args.task, config.variation_for(args.task, seed), seed,
                                               0, 0, decider=ExpertFirst(agent, k))
                episodes.append({"expert_keyframes": k, **record})
    finally:
        env.close()

    print(f"{args.task}, seeds {seeds[0]}-{seeds[-1]}: the expert's first K keyframes, then {args.checkpoint}")
    print("| K | success | episodes |\n|---|---|---|")
    rates = {}
    for k in args.expert_keyframes:
        mine = [e for e in episodes if e["expert_keyframes"] == k]
        rates[k] = sum(e["success"] for e in mine) / len(mine)
        print(f"| {k} | {100 * rates[k]:.0f} % | {len(mine)} |")
    out = {"task": args.task, "checkpoint": args.checkpoint, "seeds": [seeds[0], seeds[-1]],
           "success": {str(k): v for k, v in rates.items()}, "episodes": episodes}
    write_result(args.out, out)
    return out


if __name__ == "__main__":
    main()
