"""`strnet bench`: closed-loop benchmark of a policy checkpoint, the expert or a random agent.

`--localisation oracle` runs a learned policy with the simulator's true closest node in place of its
distance head (`strnet.evaluation.policy_agent`), so that action quality and localisation quality are
measured apart; the summary's title and rows name the mode.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from strnet.deploy.navigator import SAMPLE_CHOICES
from strnet.deploy.ros_common import add_topomap_arguments
from strnet.evaluation.policy_agent import (
    LOCALISATION_MODES,
    NavigationConfig,
    PolicyAgent,
    agent_label,
    build_reference_agent,
    reference_agent_label,
)
from strnet.evaluation.tasks import MAP_SOURCES, NODE_SPACING_M


def register(subparsers) -> None:
    p = subparsers.add_parser("bench", help="closed-loop MiniWorld benchmark (SR, collisions, path length, SPL)",
                              formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--policy", required=True,
                   help="checkpoint file/folder, or 'expert' / 'random' / 'labels' (the expert's trajectory labels "
                        "followed through the deployment's waypoint choice and PD rule)")
    p.add_argument("--arch", default=None, help="architecture of a reference checkpoint (strnet, nomad, vint)")
    p.add_argument("--task", nargs="+", default=["basic"], help="tasks: basic adaptation long_range noisy_subgoal, or 'all'")
    p.add_argument("--env", nargs="+", default=["indoor", "outdoor"], choices=["indoor", "outdoor"])
    p.add_argument("--episodes", type=int, default=50, help="episodes per task and environment")
    p.add_argument("--first-episode", type=int, default=0,
                   help="index of the first episode (e.g. 50: episodes 50-99, disjoint from the default 0-49, "
                        "to check settings chosen on those)")
    p.add_argument("--out", required=True, type=Path, help="output folder (episodes.jsonl, summary.md/json, plots)")
    p.add_argument("--image-size", nargs=2, type=int, default=[96, 96], metavar=("W", "H"))
    p.add_argument("--device", default="cpu")
    p.add_argument("--num-samples", type=int, default=8, help="action samples per step (policy agents)")
    p.add_argument("--sample-choice", default="first", choices=SAMPLE_CHOICES,
                   help="policy agents: follow sample 0 of the action samples (the reference) or their mean")
    p.add_argument("--guidance", type=float, default=NavigationConfig.guidance,
                   help="policy agents: classifier-free guidance of the denoiser by the goal, eps_masked + G (eps_goal - "
                        "eps_masked) (1: none, the reference; DDPM policies that mask their goal: strnet, nomad)")
    p.add_argument("--localisation", default="learned", choices=LOCALISATION_MODES,
                   help="policy agents: closest node from the distance head (learned) or the simulator's pose (oracle)")
    add_topomap_arguments(p)  # policy agents: --radius, --close-threshold, --arrival-threshold/-confirmations, --backtrack
    p.add_argument("--lookahead", type=int, default=0,
                   help="policy agents: the subgoal this many nodes beyond the reference's choice (clipped to the window; "
                        "0: the reference's subgoal)")
    p.add_argument("--waypoint-index", type=int, default=NavigationConfig.waypoint_index,
                   help="policy agents and the 'labels' agent: the waypoint of the predicted trajectory that the PD rule "
                        "follows (the reference's --waypoint)")
    p.add_argument("--node-spacing", type=float, default=None,
                   help=f"metres between topological-map nodes along each route (default: the tasks', {NODE_SPACING_M:g} m)")
    p.add_argument("--map-source", choices=MAP_SOURCES, default=None,
                   help="where the map nodes' poses come from: the route's path, facing along it (the tasks' default), "
                        "or the noise-free expert's drive along the route, as a robot records its map")
    p.add_argument("--plots", type=int, default=6, help="episodes plotted per task and environment (0: none)")
    p.add_argument("--threads", type=int, default=1,
                   help="torch CPU threads for a policy (1 avoids contention with the software renderer's threads)")
    p.add_argument("--batch-episodes", type=int, default=1,
                   help="episodes run at once: simulators in worker processes, one batched policy call per query and step "
                        "(strnet.evaluation.batched_runner; 1: the sequential runner)")
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--overwrite", action="store_true", help="write into a non-empty --out folder, replacing its results")
    p.set_defaults(func=run)


def load_navigation_policy(spec: str, arch: str | None, device: str):
    """The policy `--policy` names; a checkpoint of a model that does not navigate (NaviBridger's cVAE prior, what
    `strnet train -c cvae.yaml` trains) is an error naming the folder and what bench expects."""
    from strnet.config import CONFIGS
    from strnet.loading import load_policy

    policy = load_policy(spec, arch=arch, device=device)
    if not getattr(policy.config, "navigation", True):
        policies = sorted(name for name, config in CONFIGS.items() if getattr(config, "navigation", True))
        users = sorted(name for name, config in CONFIGS.items()
                       if getattr(config, "navigation", True) and "prior_checkpoint" in getattr(config, "__dataclass_fields__", {}))
        raise ValueError(
            f"--policy {spec}: this checkpoint holds a {policy.arch} model, a network trained for another policy to use, not a "
            f"navigation policy. strnet bench --policy expects the checkpoint of a navigation policy ({', '.join(policies)}): "
            f"a `strnet train` run of a policy config, or a reference checkpoint. To benchmark with this model, train a "
            f"{' or '.join(users)} policy that reads it (training YAML: prior_policy: cvae, prior_checkpoint: {spec}) and "
            "pass that run to --policy"
        )
    return policy


def build_agent(spec: str, arch: str | None, device: str, navigation: NavigationConfig | None = None, policy=None):
    """-> (agent, label for the report); `navigation`: a policy's deployment settings (None: the defaults);
    `policy`: already loaded from `spec`."""
    from strnet.evaluation.agents import AGENTS

    navigation = navigation or NavigationConfig()
    if spec in AGENTS:
        return build_reference_agent(spec, navigation), reference_agent_label(spec, navigation)

    policy = policy if policy is not None else load_navigation_policy(spec, arch, device)
    return PolicyAgent(policy, navigation, device=device), agent_label(spec, navigation)


def run(args) -> int:
    from strnet.evaluation.report import plot_trajectories, summary_markdown, write_summary
    from strnet.evaluation.runner import run_tasks
    from strnet.evaluation.tasks import TASKS, build_task
    from strnet.sim.env import NavSim, SimConfig

    from strnet.outputs import refuse_existing

    refuse_existing(args.out, args.overwrite)  # before the policy loads or a scene renders
    if args.episodes < 1:
        raise ValueError(f"--episodes must be >= 1, got {args.episodes}")
    names = TASKS.names() if args.task == ["all"] else args.task
    maps = {} if args.node_spacing is None else {"node_spacing": args.node_spacing}
    if args.map_source is not None:
        maps["map_source"] = args.map_source
    tasks = [build_task(name, env, episodes=args.episodes, first_episode=args.first_episode, **maps) for name in names for env in args.env]
    if args.threads < 1:
        raise ValueError(f"--threads must be >= 1, got {args.threads}")
    import torch

    torch.set_num_threads(args.threads)
    if args.batch_episodes < 1:
        raise ValueError(f"--batch-episodes must be >= 1, got {args.batch_episodes}")
    out = Path(args.out)
    from strnet.evaluation.agents import AGENTS

    # Loaded (and checked to be a navigation policy) before a simulator starts, for either runner.
    policy = None if args.policy in AGENTS else load_navigation_policy(args.policy, args.arch, args.device)
    navigation = NavigationConfig(num_samples=args.num_samples, localisation=args.localisation, sample_choice=args.sample_choice,
                                  guidance=args.guidance, radius=args.radius, close_threshold=args.close_threshold,
                                  arrival_threshold=args.arrival_threshold, arrival_confirmations=args.arrival_confirmations,
                                  lookahead=args.lookahead, backtrack=args.backtrack,
                                  waypoint_index=args.waypoint_index)
    if args.batch_episodes > 1:
        from strnet.evaluation.batched_runner import build_agents, run_tasks_batched

        agents, label, batcher = build_agents(args.policy, args.batch_episodes, args.arch, args.device, navigation, policy=policy)
        agent = agents[0]
        out.mkdir(parents=True, exist_ok=True)
        with open(out / "episodes.jsonl", "w") as f:
            records = run_tasks_batched(agents, tasks, SimConfig(image_size=tuple(args.image_size)), batcher=batcher,
                                        on_record=lambda r: (f.write(json.dumps(r) + "\n"), f.flush()),
                                        progress=not args.no_progress)
    else:
        agent, label = build_agent(args.policy, args.arch, args.device, navigation, policy=policy)
        sim = NavSim(SimConfig(image_size=tuple(args.image_size)), render=True)
        out.mkdir(parents=True, exist_ok=True)
        with open(out / "episodes.jsonl", "w") as f:
            records = run_tasks(sim, agent, tasks, on_record=lambda r: (f.write(json.dumps(r) + "\n"), f.flush()),
                                progress=not args.no_progress)
    if args.node_spacing is not None:
        label += f", nodes every {args.node_spacing:g} m"
    if args.map_source is not None:
        label += f", map nodes from the {args.map_source}"
    if args.first_episode:
        label += f", episodes {args.first_episode}-{args.first_episode + args.episodes - 1}"
    rows = write_summary(out, records, title=f"strnet bench: {label}", localisation=agent.localisation)
    if args.plots > 0:
        for task in tasks:
            chosen = [r for r in records if r["task"] == task.name and r["env"] == task.env]
            plot_trajectories(out / f"trajectories_{task.name}_{task.env}.png", chosen, max_panels=args.plots)
    print(summary_markdown(rows, title=f"strnet bench: {label}"))
    print(f"wrote {out / 'episodes.jsonl'}, {out / 'summary.md'}, {out / 'summary.json'} and plots")
    return 0
