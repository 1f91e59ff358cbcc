"""How well a policy's distance head localises while the expert drives, against the policy's own drives.

The privileged expert drives the benchmark's episodes (`strnet bench --policy expert`, the same
episodes by seed) while the policy's Navigator only localises beside it (`Navigator.localise`, no
actions). Two figures per episode, each over the decisions with a full context:

* `top1_at_true`: the window centred on the true node (the node nearest the pose, tracked as the
  oracle's), the fraction of decisions whose arg-min predicted distance is that node. It is the
  `learned_top1` that `strnet bench --localisation oracle` records while the policy drives.
* `closest_at_true` / `closest_ahead`: the Navigator localising on its own (its window follows its own
  closest node, as in `strnet bench`), the share of decisions at the true node and ahead of it, as the
  records of a learned-localisation bench run carry them, with `facing_away`, the share of decisions
  the robot took facing more than 45 degrees from its true node's heading.

Read against the policy's bench records on the same episodes, the two say whether the head loses
its place because of the states the policy drives into or on the expert's states too.

    python benchmarks/expert_localisation.py --policy RUN --env indoor outdoor --episodes 50 --out DIR
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Iterator

import numpy as np


def localise_beside_the_expert(policy, env: str, episodes: int, image_size: tuple[int, int], radius: int) -> Iterator[dict]:
    """One record per episode, yielded as the episode ends."""
    from strnet.deploy.backend import TorchBackend
    from strnet.deploy.navigator import Navigator, NavigatorConfig
    from strnet.deploy.topomap import Topomap
    from strnet.evaluation.agents import ExpertAgent
    from strnet.evaluation.localisation import closed_loop_trace, nearest_node
    from strnet.evaluation.runner import EpisodeLoop
    from strnet.evaluation.tasks import build_task, make_episode
    from strnet.sim.env import NavSim, SimConfig

    backend = TorchBackend(policy)
    sim = NavSim(SimConfig(image_size=image_size), render=True)
    task = build_task("basic", env)
    for index in range(episodes):
        episode = make_episode(task, index, sim.config)
        loop = EpisodeLoop(sim, episode, privileged=True)
        info, observation = loop.start()
        expert = ExpertAgent()
        expert.reset(info)
        topomap = Topomap(images=[np.asarray(image) for image in info.node_images])
        centred, free = (Navigator(backend, NavigatorConfig(radius=radius), seed=0) for _ in range(2))
        centred.reset(topomap)
        free.reset(topomap)
        true, hits, decisions, closest = 0, 0, 0, []
        while observation is not None and not loop.finished:
            true = nearest_node(observation["pose"], episode.nodes, true, radius)
            frame = np.asarray(observation["rgb"])
            seen = centred.localise(frame, closest_node=true)
            if seen.ready:
                decisions += 1
                hits += int(seen.window[0] + int(np.argmin(seen.distances)) == true)
            own = free.localise(frame)
            closest.append(-1 if not own.ready else int(own.closest_node))
            v, w = expert.act(observation)
            observation = loop.advance(v, w, expert.done)
        trace = closed_loop_trace(np.stack(loop.trajectory), episode.nodes, closest, radius)
        yield {"env": env, "episode": index, "seed": episode.seed, "steps": loop.steps, "success": loop.success,
               "decisions": decisions, "top1_at_true": hits / decisions if decisions else float("nan"),
               **{key: trace[key] for key in ("closest_at_true", "closest_ahead", "facing_away")}}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--policy", required=True, help="checkpoint (file or run folder)")
    parser.add_argument("--env", nargs="+", default=["indoor", "outdoor"], choices=["indoor", "outdoor"])
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--image-size", type=int, nargs=2, default=[32, 32])
    parser.add_argument("--radius", type=int, default=4, help="the Navigator's search radius (strnet bench --radius)")
    parser.add_argument("--out", type=Path, required=True, help="folder for episodes.jsonl and summary.json")
    args = parser.parse_args()

    import torch

    from strnet.evaluation.bench_command import load_navigation_policy

    torch.set_num_threads(1)
    policy = load_navigation_policy(args.policy, None, "cpu")
    args.out.mkdir(parents=True, exist_ok=True)
    summary = {}
    with open(args.out / "episodes.jsonl", "w") as f:
        for env in args.env:
            records = []
            for record in localise_beside_the_expert(policy, env, args.episodes, tuple(args.image_size), args.radius):
                records.append(record)
                f.write(json.dumps(record) + "\n")
                f.flush()  # an interrupted run keeps its finished episodes
            weights = np.array([r["decisions"] for r in records], dtype=float)
            summary[env] = {key: float(np.average([r[key] for r in records], weights=weights))
                            for key in ("top1_at_true", "closest_at_true", "closest_ahead", "facing_away")}
            summary[env].update(episodes=len(records), decisions=int(weights.sum()), expert_success=float(np.mean([r["success"] for r in records])))
    (args.out / "summary.json").write_text(json.dumps({"policy": str(args.policy), **summary}, indent=2))
    print("env      top-1 at the true node   closest at true / ahead   facing away   decisions")
    for env, row in summary.items():
        print(f"{env:8s} {row['top1_at_true']:22.3f}   {row['closest_at_true']:.3f} / {row['closest_ahead']:.3f}"
              f"   {row['facing_away']:11.3f}   {row['decisions']:9d}")


if __name__ == "__main__":
    main()
