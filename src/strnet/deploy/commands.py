"""`strnet topomap|navigate|serve|export ...`: the deployment commands.

    strnet topomap create OUT_DIR (--trajectory DIR | --bag BAG [--preset NAME] | --frames DIR)
                          [--every-s S | --every-m M | --every-n N]
    strnet navigate --checkpoint CKPT --replay DIR_OR_BAG [--preset NAME] [--topomap DIR | --goal-image IMG] --out OUT
                    [--video mp4|gif|both|none] [--backend onnx]
    strnet serve CKPT [--host 127.0.0.1 --port 8888] [--topomap DIR ...] [--backend onnx]
    strnet export onnx CKPT OUT_DIR [--config YAML]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def _spacing(parser: argparse.ArgumentParser) -> None:
    group = parser.add_mutually_exclusive_group()
    group.add_argument("--every-s", type=float, help="one node every S seconds")
    group.add_argument("--every-m", type=float, help="one node every M metres of path (needs poses)")
    group.add_argument("--every-n", type=int, help="one node every N frames")


def _topomap_create(args: argparse.Namespace) -> int:
    from strnet.deploy.topomap import Topomap

    spacing = {"every_s": args.every_s, "every_m": args.every_m, "every_n": args.every_n}
    if args.trajectory:
        topomap = Topomap.from_trajectory(args.trajectory, frame_rate=args.frame_rate, **spacing)
    elif args.bag:
        topomap = Topomap.from_bag(args.bag, args.image_topic, args.odom_topic, preset=args.preset, **spacing)
    else:
        from strnet.deploy.replay import iter_frames

        frames = list(iter_frames(args.frames))
        timestamps = [i / args.frame_rate for i in range(len(frames))]
        topomap = Topomap.from_frames(frames, timestamps=timestamps, source=f"frames:{args.frames}", **spacing)
    topomap.save(args.out_dir)
    print(f"topomap with {len(topomap)} nodes written to {args.out_dir}")
    return 0


def _navigator_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", help="training YAML / config.yaml with image_size etc. (default: config.yaml next to the checkpoint)")
    parser.add_argument("--backend", choices=("torch", "onnx"), default="torch", help="onnx: CKPT is a folder from `strnet export onnx`")
    parser.add_argument("--robot-config", help="reference robot.yaml (max_v, max_w, frame_rate, ...)")
    parser.add_argument("--radius", type=int, default=4, help="localisation window radius in nodes")
    parser.add_argument("--close-threshold", type=float, default=3.0)
    parser.add_argument("--waypoint", type=int, default=2, help="index of the followed waypoint")
    parser.add_argument("--num-samples", type=int, default=8)
    parser.add_argument("--device", default=None)
    parser.add_argument("--seed", type=int, default=0)


def _navigate(args: argparse.Namespace) -> int:
    from strnet.deploy.projection import CameraModel
    from strnet.deploy.replay import run_replay, video_outputs
    from strnet.deploy.ros_common import build_navigator

    video_outputs(args.video)  # a missing MP4 encoder fails before the checkpoint loads
    navigator, goal = build_navigator(args)
    navigator.config.mode = args.mode
    camera = CameraModel.from_yaml(args.camera) if args.camera else None
    summary = run_replay(
        navigator, args.replay, args.out, camera=camera, goal=goal, image_topic=args.image_topic,
        max_frames=args.max_frames, video=args.video, odom_topic=args.odom_topic, preset=args.preset,
    )
    print(json.dumps(summary, indent=2))
    return 0


def _serve(args: argparse.Namespace) -> int:
    from strnet.deploy.ros_common import build_navigator
    from strnet.deploy.server import PolicyServer
    from strnet.deploy.topomap import Topomap

    navigator, _ = build_navigator(argparse.Namespace(**{**vars(args), "topomap": None, "goal_image": None}))
    topomaps = {Path(folder).name: Topomap.load(folder) for folder in args.topomap or []}
    server = PolicyServer(navigator.backend, navigator.config, topomaps, max_bytes=args.max_bytes, algo=args.algo or navigator.backend.arch)
    httpd = server.make_http_server(args.host, args.port)
    print(f"strnet serve: {navigator.backend.arch} ({navigator.backend.name}) on http://{args.host}:{httpd.server_address[1]}", flush=True)
    try:
        httpd.serve_forever()
    finally:
        httpd.server_close()
    return 0


def _export_onnx(args: argparse.Namespace) -> int:
    from strnet.deploy.backend import load_policy
    from strnet.deploy.onnx_export import export_onnx

    paths = export_onnx(load_policy(args.checkpoint, args.config, trust_pickle=args.trust_pickle), args.out_dir, optimize=not args.no_optimize)
    for name, path in paths.items():
        print(f"{name:16s} {path}")
    return 0


def _bag_preset(parser: argparse.ArgumentParser) -> None:
    from strnet.data.rosbag import BAG_PRESETS  # light (rosbags itself loads when a bag is read)

    parser.add_argument(
        "--preset", choices=BAG_PRESETS.names(),
        help="bag topic preset (as in data convert-bag): its topics and yaw offset (default: any preset's topics found)",
    )


def register(subparsers: argparse._SubParsersAction) -> None:
    topomap = subparsers.add_parser("topomap", help="build topological maps")
    topomap_sub = topomap.add_subparsers(dest="topomap_command", metavar="ACTION")
    topomap_sub.required = True
    create = topomap_sub.add_parser("create", help="a topomap from a GNM trajectory, a ROS bag or a folder of frames")
    create.add_argument("out_dir")
    source = create.add_mutually_exclusive_group(required=True)
    source.add_argument("--trajectory", help="GNM trajectory folder (0.jpg ..., traj_data.pkl)")
    source.add_argument("--bag", help="ROS 1 / ROS 2 bag (needs the data extra)")
    source.add_argument("--frames", help="folder of numbered images")
    create.add_argument("--image-topic")
    create.add_argument("--odom-topic", help="odometry topic of a bag (default: a preset's; a bag without odometry has no poses)")
    _bag_preset(create)
    create.add_argument("--frame-rate", type=float, default=4.0, help="Hz of the trajectory / frame folder (for --every-s)")
    _spacing(create)
    create.set_defaults(func=_topomap_create)

    navigate = subparsers.add_parser("navigate", help="replay recorded frames through the navigator, writing overlays")
    navigate.add_argument("--checkpoint", required=True, help="checkpoint (or ONNX folder with --backend onnx)")
    navigate.add_argument("--replay", required=True, help="folder of numbered frames / GNM trajectory, or a ROS bag")
    goal = navigate.add_mutually_exclusive_group()
    goal.add_argument("--topomap", help="topomap folder; with neither this nor --goal-image the robot explores")
    goal.add_argument("--goal-image")
    navigate.add_argument("--out", required=True, help="output folder: overlays/, decisions.jsonl, replay.mp4 / replay.gif")
    navigate.add_argument("--camera", help="camera YAML (camera_matrix, dist_coeffs, camera_height, camera_x_offset)")
    navigate.add_argument("--image-topic", help="image topic when replaying a bag")
    navigate.add_argument("--odom-topic", help="odometry topic when replaying a bag (default: a preset's, or none if the bag has none)")
    _bag_preset(navigate)
    navigate.add_argument(
        "--video", choices=("mp4", "gif", "both", "none"),  # replay.VIDEO_OUTPUTS; not imported, the CLI starts light
        help="video of the overlays: H.264 MP4 (needs PyAV, the deploy extra), GIF, both or none "
             "(default: mp4 when PyAV is installed, else gif)",
    )
    navigate.add_argument("--max-frames", type=int)
    navigate.add_argument("--mode", choices=("cached", "uncached", "reference"), default="cached")
    _navigator_args(navigate)
    navigate.set_defaults(func=_navigate)

    serve = subparsers.add_parser("serve", help="HTTP policy server (NavDP baseline protocol + topomap endpoints)")
    serve.add_argument("checkpoint")
    serve.add_argument("--host", default="127.0.0.1")
    serve.add_argument("--port", type=int, default=8888)
    serve.add_argument("--topomap", action="append", help="topomap folder served under its folder name (repeatable)")
    serve.add_argument("--max-bytes", type=int, default=16 * 1024 * 1024, help="largest accepted request body")
    serve.add_argument("--algo", help="name returned as 'algo' (default: the architecture)")
    _navigator_args(serve)
    serve.set_defaults(func=_serve)

    export = subparsers.add_parser("export", help="export a policy for deployment")
    export_sub = export.add_subparsers(dest="export_format", metavar="FORMAT")
    export_sub.required = True
    onnx = export_sub.add_parser("onnx", help="ONNX graphs: obs trunk, goal trunk, fusion, noise predictor / action head, distance head")
    onnx.add_argument("checkpoint")
    onnx.add_argument("out_dir")
    onnx.add_argument("--config", help="training YAML / config.yaml (default: config.yaml next to the checkpoint)")
    onnx.add_argument("--trust-pickle", action="store_true", help="allow a pickled (reference ViNT) checkpoint")
    onnx.add_argument("--no-optimize", action="store_true", help="skip the exporter's graph optimiser (faster export)")
    onnx.set_defaults(func=_export_onnx)
