"""`strnet data ...`: convert, split, check and inspect GNM datasets.

    strnet data convert-recon IN_DIR OUT_DIR
    strnet data convert-bag BAG... OUT_DIR (--preset NAME | --image-topic T --odom-topic T) [--rate 4]
    strnet data split DATA_DIR SPLIT_DIR [--train-frac 0.8 --seed 0 --dataset-name NAME]
    strnet data check DATA_DIR [--context-size 3 --len-traj-pred 8 --waypoint-spacing 1 ...]
    strnet data show DATA_DIR TRAJ --index I --out FILE.png

Converters exit 0 when every source converted (or was converted before), 1 when some source was
skipped (each skip is printed with its reason), and 2 on a usage or input error.
"""

from __future__ import annotations

import argparse
import sys


def _convert_recon(args: argparse.Namespace) -> int:
    from strnet.data.recon import convert_recon

    report = convert_recon(args.in_dir, args.out_dir, progress=not args.no_progress)
    print(report.summary())
    return 1 if report.skipped else 0


def _convert_bag(args: argparse.Namespace) -> int:
    from strnet.data.rosbag import convert_bags

    if len(args.paths) < 2:
        raise ValueError("convert-bag needs at least one BAG and the OUT_DIR")
    *bags, out_dir = args.paths
    report = convert_bags(
        bags,
        out_dir,
        preset=args.preset,
        image_topic=args.image_topic,
        odom_topic=args.odom_topic,
        rate=args.rate,
        min_frames=args.min_frames,
        ang_offset=args.ang_offset,
        resize=args.resize,
        progress=not args.no_progress,
    )
    print(report.summary())
    return 1 if report.skipped else 0


def _split(args: argparse.Namespace) -> int:
    from strnet.data.splits import TRAJ_NAMES_FILE, read_split, write_split

    folders = write_split(args.data_dir, args.split_dir, args.train_frac, args.seed, args.dataset_name)
    for split, folder in folders.items():
        path = folder / TRAJ_NAMES_FILE
        count = len(read_split(folder)) if path.read_text().strip() else 0
        print(f"{split}: {count} trajectories -> {path}")
    return 0


def _check(args: argparse.Namespace) -> int:
    from strnet.data.check import check_dataset

    problems, checked = check_dataset(
        args.data_dir,
        progress=not args.no_progress,
        context_size=args.context_size,
        len_traj_pred=args.len_traj_pred,
        waypoint_spacing=args.waypoint_spacing,
        end_slack=args.end_slack,
        max_step=args.max_step,
        decode=not args.no_decode,
    )
    for problem in problems:
        print(problem)
    errors = sum(p.severity == "error" for p in problems)
    warnings = len(problems) - errors
    print(f"checked {checked} trajectory folders in {args.data_dir}: {errors} errors, {warnings} warnings")
    return 1 if errors else 0


def _show(args: argparse.Namespace) -> int:
    from strnet.data.config import metric_waypoint_spacing
    from strnet.data.show import render_sample

    spacing = args.metric_waypoint_spacing
    if spacing is None:
        spacing = metric_waypoint_spacing(args.dataset) if args.dataset else 1.0
    out = render_sample(
        args.data_dir,
        args.trajectory,
        args.index,
        args.out,
        context_size=args.context_size,
        len_traj_pred=args.len_traj_pred,
        waypoint_spacing=args.waypoint_spacing,
        goal_offset=args.goal_offset,
        image_size=args.image_size,
        metric_waypoint_spacing=spacing,
    )
    print(f"wrote {out}")
    return 0


def _add_sampling_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--context-size", type=int, default=3, help="context frames before the current one (default 3)")
    parser.add_argument("--len-traj-pred", type=int, default=8, help="predicted waypoints (default 8)")
    parser.add_argument("--waypoint-spacing", type=int, default=1, help="frames per waypoint (default 1)")


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the `data` command and its sub-commands."""
    data = subparsers.add_parser("data", help="convert, split, check and inspect GNM datasets")
    commands = data.add_subparsers(dest="data_command", metavar="SUBCOMMAND")
    commands.required = True

    recon = commands.add_parser("convert-recon", help="RECON HDF5 files -> GNM trajectory folders")
    recon.add_argument("in_dir", help="folder of RECON .hdf5 files (searched recursively)")
    recon.add_argument("out_dir", help="output dataset folder")
    recon.add_argument("--no-progress", action="store_true", help="no progress bar")
    recon.set_defaults(func=_convert_recon)

    from strnet.data.rosbag import BAG_PRESETS

    bag = commands.add_parser(
        "convert-bag",
        help="ROS 1 / ROS 2 bags -> GNM trajectory folders (no ROS install needed)",
        description="The last positional argument is OUT_DIR. Explicit topics override the preset's.",
    )
    bag.add_argument("paths", nargs="+", metavar="BAG... OUT_DIR", help="bags (.bag, ROS 2 folders, .mcap) then the output folder")
    bag.add_argument("--preset", choices=BAG_PRESETS.names(), help="topic preset of a public dataset")
    bag.add_argument("--image-topic", help="sensor_msgs/CompressedImage or sensor_msgs/Image topic")
    bag.add_argument("--odom-topic", help="nav_msgs/Odometry topic")
    bag.add_argument("--rate", type=float, default=4.0, help="sampling rate in Hz (default 4)")
    bag.add_argument("--min-frames", type=int, default=10, help="shortest forward run kept as a trajectory (default 10)")
    bag.add_argument("--ang-offset", type=float, default=None, help="radians added to every yaw (default: the preset's, else 0)")
    bag.add_argument("--resize", type=int, nargs=2, metavar=("W", "H"), help="crop to 4:3 and resize frames (default: keep)")
    bag.add_argument("--no-progress", action="store_true", help="no progress bar")
    bag.set_defaults(func=_convert_bag)

    split = commands.add_parser("split", help="write <SPLIT_DIR>/<dataset>/{train,test}/traj_names.txt")
    split.add_argument("data_dir", help="dataset folder of trajectory folders")
    split.add_argument("split_dir", help="folder of splits")
    split.add_argument("--train-frac", type=float, default=0.8, help="fraction of trajectories for train (default 0.8)")
    split.add_argument("--seed", type=int, default=0, help="shuffle seed (default 0)")
    split.add_argument("--dataset-name", help="name of the split sub-folder (default: DATA_DIR's name)")
    split.set_defaults(func=_split)

    check = commands.add_parser("check", help="report every problem of a dataset folder; exit 1 on errors")
    check.add_argument("data_dir", help="dataset folder of trajectory folders")
    _add_sampling_arguments(check)
    check.add_argument("--end-slack", type=int, default=0, help="frames left unused at the end (default 0)")
    check.add_argument("--max-step", type=float, default=5.0, help="largest plausible move between frames in metres (default 5)")
    check.add_argument("--no-decode", action="store_true", help="check that frames exist but do not decode them")
    check.add_argument("--no-progress", action="store_true", help="no progress bar")
    check.set_defaults(func=_check)

    show = commands.add_parser("show", help="draw a sample's context, goal and action labels to a PNG")
    show.add_argument("data_dir", help="dataset folder")
    show.add_argument("trajectory", help="trajectory folder name")
    show.add_argument("--index", type=int, required=True, help="current frame")
    show.add_argument("--out", required=True, help="output PNG file")
    _add_sampling_arguments(show)
    show.add_argument("--goal-offset", type=int, default=10, help="goal distance in waypoints (default 10, clamped to the end)")
    show.add_argument("--image-size", type=int, nargs=2, default=[96, 96], metavar=("W", "H"), help="model input size (default 96 96)")
    show.add_argument("--dataset", help="dataset name for metric_waypoint_spacing from data_config.yaml")
    show.add_argument("--metric-waypoint-spacing", type=float, help="metres per frame (overrides --dataset)")
    show.set_defaults(func=_show)


if __name__ == "__main__":  # pragma: no cover - convenience
    from strnet.cli import main

    sys.exit(main(["data", *sys.argv[1:]]))
