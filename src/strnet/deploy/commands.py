"""`strnet topomap|navigate|serve|export ...`: the deployment commands.

    strnet topomap create OUT_DIR (--trajectory DIR | --bag BAG [--preset NAME] | --frames DIR)
                          [--every-s S | --every-m M | --every-n N]
    strnet navigate --checkpoint CKPT --replay DIR_OR_BAG [--preset NAME] [--topomap DIR | --goal-image IMG] --out OUT
                    [--video mp4|gif|both|none] [--backend onnx]
    strnet serve CKPT [--host 127.0.0.1 --port 8888] [--topomap DIR ...] [--backend onnx] [--robot-config robot.yaml]
                 [--crop none|4:3] [--channel-order bgr|rgb] [--trajectory spline|waypoints] [--stop-distance D|client]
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


def _relocate(value, temp: Path, final: Path):
    """`value` with paths under the temporary output folder `temp` pointing into `final` instead."""
    if isinstance(value, dict):
        return {k: _relocate(v, temp, final) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return type(value)(_relocate(v, temp, final) for v in value)
    if isinstance(value, (str, Path)) and Path(value).is_relative_to(temp):
        return type(value)(final / Path(value).relative_to(temp))
    return value


def _topomap_create(args: argparse.Namespace) -> int:
    from strnet.deploy.topomap import Topomap
    from strnet.outputs import refuse_existing, staged_dir

    refuse_existing(args.out_dir, args.overwrite)  # before a bag is read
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
    with staged_dir(args.out_dir, overwrite=args.overwrite) as temp:
        topomap.save(temp)
    print(f"topomap with {len(topomap)} nodes written to {args.out_dir}")
    return 0


def _navigator_args(parser: argparse.ArgumentParser) -> None:
    from strnet.deploy.ros_common import add_navigation_arguments

    parser.add_argument("--config", help="training YAML / config.yaml with image_size etc. (default: config.yaml next to the checkpoint)")
    parser.add_argument("--backend", choices=("torch", "onnx"), default="torch", help="onnx: CKPT is a folder from `strnet export onnx`")
    parser.add_argument("--robot-config", help="reference robot.yaml (max_v, max_w, frame_rate, ...)")
    add_navigation_arguments(parser)


def _navigate(args: argparse.Namespace) -> int:
    from strnet.deploy.projection import CameraModel
    from strnet.deploy.replay import run_replay, video_outputs
    from strnet.deploy.ros_common import build_navigator
    from strnet.outputs import refuse_existing, staged_dir

    refuse_existing(args.out, args.overwrite)  # before the checkpoint loads
    video_outputs(args.video)  # a missing MP4 encoder fails before the checkpoint loads
    navigator, goal = build_navigator(args)
    navigator.config.mode = args.mode
    camera = CameraModel.from_yaml(args.camera) if args.camera else None
    with staged_dir(args.out, overwrite=args.overwrite) as temp:
        summary = run_replay(
            navigator, args.replay, temp, camera=camera, goal=goal, image_topic=args.image_topic,
            max_frames=args.max_frames, video=args.video, odom_topic=args.odom_topic, preset=args.preset,
        )
    summary = _relocate(summary, temp, Path(args.out))
    print(json.dumps(summary, indent=2))
    return 0


def _serve(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from strnet.deploy.navdp import NAVDP_ROBOT
    from strnet.deploy.ros_common import build_navigator
    from strnet.deploy.navdp_server import PolicyServer, ServeOptions, ServerLimits
    from strnet.deploy.topomap import Topomap

    stop = args.stop_distance if args.stop_distance == "client" else _stop_distance(args.stop_distance)
    options = ServeOptions(channel_order=args.channel_order, trajectory=args.trajectory, stop_distance=stop)
    limits = ServerLimits(max_bytes=args.max_bytes, max_image_pixels=args.max_image_pixels, max_json_depth=args.max_json_depth,
                          read_timeout=args.read_timeout)
    navigator, _ = build_navigator(argparse.Namespace(**{**vars(args), "topomap": None, "goal_image": None}))
    # Without --robot-config the scale is NavDP's (its baselines' robot_config.yaml), not strnet's default robot.
    config = replace(navigator.config, crop=args.crop, robot=navigator.config.robot if args.robot_config else NAVDP_ROBOT)
    topomaps = {Path(folder).name: Topomap.load(folder) for folder in args.topomap or []}
    server = PolicyServer(navigator.backend, config, topomaps, limits=limits, options=options, algo=args.algo or navigator.backend.arch)
    try:
        httpd = server.make_http_server(args.host, args.port)
    except OSError as error:  # a port in use, an address not of this machine: name host and port
        raise OSError(error.errno, error.strerror or str(error), f"{args.host}:{args.port}") from error
    print(f"strnet serve: {navigator.backend.arch} ({navigator.backend.name}) on http://{args.host}:{httpd.server_address[1]}; "
          f"{config.robot.metres_per_unit:.4f} m per unit, crop {config.crop}, {options.channel_order.upper()} images, "
          f"stop distance {options.stop_distance}", flush=True)
    try:
        httpd.serve_forever()
    finally:
        httpd.server_close()
    return 0


def _stop_distance(value: str) -> float:
    try:
        return float(value)
    except ValueError:
        raise ValueError(f"--stop-distance {value!r}: expected a number or 'client'") from None


def _export_onnx(args: argparse.Namespace) -> int:
    from strnet.loading import load_policy
    from strnet.deploy.onnx_export import export_onnx
    from strnet.outputs import refuse_existing, staged_dir

    refuse_existing(args.out_dir, args.overwrite)  # before the checkpoint loads
    policy = load_policy(args.checkpoint, args.config, trust_pickle=args.trust_pickle)
    with staged_dir(args.out_dir, overwrite=args.overwrite) as temp:
        paths = export_onnx(policy, temp, optimize=not args.no_optimize)
    paths = _relocate(paths, temp, Path(args.out_dir))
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
    create.add_argument("--overwrite", action="store_true", help="replace a non-empty OUT_DIR")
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
    navigate.add_argument("--overwrite", action="store_true", help="replace a non-empty --out folder")
    navigate.add_argument("--max-frames", type=int)
    navigate.add_argument("--mode", choices=("cached", "uncached", "reference"), default="cached")
    _navigator_args(navigate)
    navigate.set_defaults(func=_navigate)

    serve = subparsers.add_parser("serve", help="HTTP policy server (NavDP baseline protocol + topomap endpoints)")
    serve.add_argument("checkpoint")
    serve.add_argument("--host", default="127.0.0.1")
    serve.add_argument("--port", type=int, default=8888)
    serve.add_argument("--topomap", action="append", help="topomap folder served under its folder name (repeatable)")
    serve.add_argument("--algo", help="name returned as 'algo' (default: the architecture)")
    serve.add_argument("--crop", choices=("none", "4:3"), default="none",
                       help="frame preprocessing: none = resize only, as NavDP and the reference navigate.py; 4:3 = the training crop")
    serve.add_argument("--channel-order", choices=("bgr", "rgb"), default="bgr",
                       help="colour order inside the uploaded files: bgr = NavDP's client (OpenCV-encoded RGB arrays)")
    serve.add_argument("--trajectory", choices=("spline", "waypoints"), default="spline",
                       help="spline = NavDP's (10 L + 1, 2) points through the origin and the waypoints; waypoints = the L raw waypoints")
    serve.add_argument("--stop-distance", default="7",
                       help="zero the image-goal trajectories when the predicted distance is at most this (NavDP: 7); "
                            "'client': use the stop_threshold sent to /navigator_reset")
    serve.add_argument("--max-bytes", type=int, default=16 * 1024 * 1024, help="largest accepted request body")
    serve.add_argument("--max-image-pixels", type=int, default=1 << 25, help="largest accepted image (all frames stacked), from its header")
    serve.add_argument("--max-json-depth", type=int, default=32, help="deepest accepted JSON nesting")
    serve.add_argument("--read-timeout", type=float, default=30.0, help="seconds a connection may stay silent before it is closed")
    _navigator_args(serve)
    # NavDP's baselines sample 16 trajectories and scale by their robot_config.yaml (used without --robot-config).
    serve.set_defaults(num_samples=16)
    serve.set_defaults(func=_serve)

    export = subparsers.add_parser("export", help="export a policy for deployment")
    export_sub = export.add_subparsers(dest="export_format", metavar="FORMAT")
    export_sub.required = True
    onnx = export_sub.add_parser("onnx", help="ONNX graphs: obs trunk, goal trunk, fusion, distance head and the policy's action graphs "
                                "(noise predictor, action head, or NaviBridger's bridge denoiser and its prior's graphs)")
    onnx.add_argument("checkpoint")
    onnx.add_argument("out_dir")
    onnx.add_argument("--config", help="training YAML / config.yaml (default: config.yaml next to the checkpoint)")
    onnx.add_argument("--trust-pickle", action="store_true", help="allow a pickled (reference ViNT) checkpoint")
    onnx.add_argument("--no-optimize", action="store_true", help="skip the exporter's graph optimiser (faster export)")
    onnx.add_argument("--overwrite", action="store_true", help="replace a non-empty OUT_DIR")
    onnx.set_defaults(func=_export_onnx)
