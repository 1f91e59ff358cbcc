"""`strnet sim generate` (GNM datasets from the expert), `strnet sim dagger` (the expert's labels from a policy's
states) and `strnet sim topomap` (evaluation maps)."""

from __future__ import annotations

import argparse
from pathlib import Path


TURN_SPEED_HELP = ("forward speed (m/s) {who} keeps while it turns towards a path more than 1 rad to the side "
                   "(0: on the spot, where position-only waypoint labels do not show the turn's direction)")


def register(subparsers) -> None:
    from strnet.deploy.navigator import NavigatorConfig
    from strnet.evaluation.policy_agent import LOCALISATION_MODES

    sim = subparsers.add_parser("sim", help="MiniWorld simulator: generate data, write topological maps")
    sub = sim.add_subparsers(dest="sim_command", metavar="SIM_COMMAND")
    sub.required = True

    g = sub.add_parser("generate", help="write a GNM-format dataset from noisy expert runs",
                       formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    g.add_argument("--out", required=True, type=Path)
    g.add_argument("--scenes", required=True, type=int, help="number of scenes (seeds seed-start ...)")
    g.add_argument("--name", default="strnet_sim", help="dataset name (folder and data_config key)")
    g.add_argument("--families", nargs="+", default=["indoor", "outdoor"], help="scene families, used in turn")
    g.add_argument("--seed-start", type=int, default=0, help="first scene seed; data seeds are [0, 1000000)")
    g.add_argument("--trajs-per-scene", type=int, default=2)
    g.add_argument("--branches", type=int, default=1,
                   help="consecutive routes of a scene that share one start pose (and go to different goals)")
    g.add_argument("--min-length", type=float, default=4.0)
    g.add_argument("--max-length", type=float, default=20.0)
    g.add_argument("--image-size", nargs=2, type=int, default=[96, 96], metavar=("W", "H"))
    g.add_argument("--test-fraction", type=float, default=0.1)
    g.add_argument("--v-noise", type=float, default=0.05, help="std of added forward speed noise (m/s)")
    g.add_argument("--w-noise", type=float, default=0.15, help="std of added turn rate noise (rad/s)")
    g.add_argument("--turn-speed", type=float, default=0.0, help=TURN_SPEED_HELP.format(who="the expert"))
    g.add_argument("--excursion-prob", type=float, default=0.02, help="per-step chance of a deliberate excursion")
    g.add_argument("--split-excursions", action="store_true",
                   help="cut drives at each excursion so that no label contains one; recoveries become trajectories")
    g.add_argument("--recovery-context", type=int, default=3,
                   help="with --split-excursions: frames kept before each recovery as its history "
                        "(context_size * waypoint_spacing of the training config)")
    g.add_argument("--workers", type=int, default=1, help="processes (one MiniWorld renderer each)")
    g.add_argument("--no-progress", action="store_true")
    g.add_argument("--overwrite", action="store_true",
                   help="write into an existing non-empty dataset folder OUT/NAME, replacing its trajectories")
    g.set_defaults(func=run_generate)

    d = sub.add_parser("dagger", help="a GNM dataset of the expert taking over from the states a trained policy drives into",
                       formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    d.add_argument("--policy", required=True, help="checkpoint (file or run folder) of the policy that drives")
    d.add_argument("--out", required=True, type=Path)
    d.add_argument("--scenes", required=True, type=int, help="number of scenes (seeds seed-start ...), one policy drive each")
    d.add_argument("--name", default="strnet_dagger", help="dataset name (folder and data_config key)")
    d.add_argument("--families", nargs="+", default=["indoor", "outdoor"], choices=["indoor", "outdoor"],
                   help="scene families (basic-task routes), used in turn")
    d.add_argument("--seed-start", type=int, default=500_000,
                   help="first scene seed; data seeds are [0, 1000000), away from sim generate's by default")
    d.add_argument("--image-size", nargs=2, type=int, default=[96, 96], metavar=("W", "H"))
    d.add_argument("--num-samples", type=int, default=4, help="the policy's action samples per step")
    d.add_argument("--localisation", default="learned", choices=LOCALISATION_MODES,
                   help="the policy's closest node: its distance head (as deployed) or the simulator's pose")
    d.add_argument("--radius", type=int, default=NavigatorConfig.radius,
                   help="topological-map nodes searched on each side of the closest one (as strnet bench --radius)")
    d.add_argument("--close-threshold", type=float, default=NavigatorConfig.close_threshold,
                   help="the subgoal is the node after the closest when the closest one's predicted distance is below "
                        "this (as strnet bench --close-threshold; inf: always the next node)")
    d.add_argument("--takeover-every", type=int, default=8, help="policy steps between the expert's take-overs")
    d.add_argument("--context", type=int, default=3,
                   help="policy frames kept before each take-over as history (context_size * waypoint_spacing)")
    d.add_argument("--max-policy-steps", type=int, default=240, help="the policy's drive ends after this many steps")
    d.add_argument("--test-fraction", type=float, default=0.0)
    d.add_argument("--v-noise", type=float, default=0.05, help="std of the expert's added forward speed noise (m/s)")
    d.add_argument("--w-noise", type=float, default=0.15, help="std of the expert's added turn rate noise (rad/s)")
    d.add_argument("--turn-speed", type=float, default=0.0, help=TURN_SPEED_HELP.format(who="the expert taking over"))
    d.add_argument("--workers", type=int, default=1, help="processes (one renderer and one policy each)")
    d.add_argument("--node-pairs", action="store_true",
                   help="also write NAME_pairs: each drive's frames against its map's nodes, labelled by distance, for the "
                        "distance head (train with node_pairs: true)")
    d.add_argument("--no-progress", action="store_true")
    d.add_argument("--overwrite", action="store_true",
                   help="write into an existing non-empty dataset folder OUT/NAME, replacing its trajectories")
    d.set_defaults(func=run_dagger)

    t = sub.add_parser("topomap", help="write the topological maps of evaluation episodes",
                       formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    t.add_argument("--out", required=True, type=Path)
    t.add_argument("--task", default="long_range")
    t.add_argument("--env", default="indoor", choices=["indoor", "outdoor"])
    t.add_argument("--episodes", type=int, default=5)
    t.add_argument("--image-size", nargs=2, type=int, default=[96, 96], metavar=("W", "H"))
    t.set_defaults(func=run_topomap)


def run_generate(args) -> int:
    from strnet.outputs import refuse_existing

    # A second run into the same dataset would mix two datasets' trajectories: refuse before rendering.
    refuse_existing(args.out / args.name, args.overwrite, "pass --overwrite to replace its trajectories")
    from strnet.sim.datagen import GenerateConfig, generate_dataset
    from strnet.sim.expert import NoiseConfig, PursuitConfig

    config = GenerateConfig(
        out=str(args.out), scenes=args.scenes, name=args.name, families=tuple(args.families), seed_start=args.seed_start,
        trajs_per_scene=args.trajs_per_scene, branches=args.branches, min_length=args.min_length, max_length=args.max_length,
        image_size=tuple(args.image_size), test_fraction=args.test_fraction,
        noise=NoiseConfig(v_std=args.v_noise, w_std=args.w_noise, excursion_prob=args.excursion_prob), workers=args.workers,
        split_excursions=args.split_excursions, recovery_context=args.recovery_context,
        pursuit=PursuitConfig(turn_speed=args.turn_speed),
    )
    summary = generate_dataset(config, progress=not args.no_progress)
    print(f"wrote {summary['trajectories']} trajectories ({summary['frames']} frames; train {summary['train']}, "
          f"test {summary['test']}) to {args.out / args.name}; metric_waypoint_spacing "
          f"{summary['metric_waypoint_spacing']:.4f} m; outcomes {summary['outcomes']}")
    return 0


def run_dagger(args) -> int:
    from strnet.outputs import refuse_existing

    refuse_existing(args.out / args.name, args.overwrite, "pass --overwrite to replace its trajectories")
    if args.node_pairs:
        refuse_existing(args.out / f"{args.name}_pairs", args.overwrite, "pass --overwrite to replace its trajectories")
    from strnet.sim.dagger import DaggerConfig, collect_dagger
    from strnet.sim.expert import NoiseConfig, PursuitConfig

    config = DaggerConfig(
        policy=str(args.policy), out=str(args.out), scenes=args.scenes, name=args.name, families=tuple(args.families),
        seed_start=args.seed_start, image_size=tuple(args.image_size), num_samples=args.num_samples,
        localisation=args.localisation, radius=args.radius, close_threshold=args.close_threshold,
        takeover_every=args.takeover_every, context=args.context,
        max_policy_steps=args.max_policy_steps, test_fraction=args.test_fraction,
        noise=NoiseConfig(v_std=args.v_noise, w_std=args.w_noise), workers=args.workers,
        node_pairs=args.node_pairs, pursuit=PursuitConfig(turn_speed=args.turn_speed),
    )
    summary = collect_dagger(config, progress=not args.no_progress)
    print(f"wrote {summary['trajectories']} trajectories ({summary['frames']} frames; train {summary['train']}, "
          f"test {summary['test']}) to {args.out / args.name} from {summary['policy_drives']} policy drives "
          f"({summary['policy_steps']} steps; outcomes {summary['policy_outcomes']}); metric_waypoint_spacing "
          f"{summary['metric_waypoint_spacing']:.4f} m")
    if "node_pairs" in summary:
        pairs = summary["node_pairs"]
        print(f"wrote {pairs['pairs']} node pairs ({pairs['trajectories']} drive and map trajectories) to {args.out / pairs['name']}")
    return 0


def run_topomap(args) -> int:
    from strnet.evaluation.tasks import build_task, make_episode
    from strnet.sim.env import NavSim, SimConfig
    from strnet.sim.topomap import write_topomap

    task = build_task(args.task, args.env)
    sim = NavSim(SimConfig(image_size=tuple(args.image_size)), render=True)
    for i in range(args.episodes):
        episode = make_episode(task, i, sim.config)
        sim.load(episode.layout, grid=episode.grid)
        images = [sim.observe(p) for p in episode.nodes]
        meta = {"task": task.name, "env": task.env, "episode": i, "family": task.family, "seed": episode.seed,
                "start": [float(v) for v in episode.start], "goal": [float(v) for v in episode.goal],
                "route_length": float(episode.shortest_path)}
        folder = write_topomap(args.out / f"{task.name}_{task.env}_{i:03d}", images, episode.nodes, meta)
        print(f"{folder}: {len(images)} nodes, route {episode.shortest_path:.1f} m")
    return 0
