"""`usv-nmpc collect` (excite the plant, write a dataset) and `usv-nmpc dataset check FILE`."""
from __future__ import annotations

import argparse
from pathlib import Path

from ..config import NU_MAX, NU_MIN, NU_NAMES, TS
from ..utils.limits import LIMITS
from .args import (add_allow_large, add_force, add_plant, check_sizes, existing_file, nonneg_float, output_csv,
                   positive_float, seed)


def _range_summary(ds) -> str:
    """u/v/r ranges next to the boat's declared ones (sidecar plant_limits), else Table 4.4's (the Heron),
    e.g. 'u [-1.80, 2.73] (Tab. 4.4 [-1.78, 2.68])' or 'u [-3.27, 3.27] (TwinBoat [-3.30, 3.30])'."""
    lo, hi, whose = NU_MIN, NU_MAX, "Tab. 4.4"
    raw = (ds.meta or {}).get("plant_limits")
    if isinstance(raw, dict):
        from ..plant.base import PlantLimits

        try:
            lim = PlantLimits.from_dict(raw)
        except ValueError:
            lim = None
        if lim is not None and lim.has_velocity_ranges:  # the Heron's are Table 4.4's
            lo, hi = lim.nu_min, lim.nu_max
            whose = "Tab. 4.4" if (list(lo), list(hi)) == (list(NU_MIN), list(NU_MAX)) else lim.name
        elif lim is not None:
            whose = None  # a boat without velocity ranges: nothing to compare with
    parts = []
    for i, name in enumerate(NU_NAMES):
        col = ds.nu[:, i]
        parts.append(f"{name} [{col.min():.2f}, {col.max():.2f}]"
                     + (f" ({whose} [{lo[i]:.2f}, {hi[i]:.2f}])" if whose else ""))
    return ", ".join(parts)


def _bag_path(text: str) -> Path:
    p = Path(text)
    if not p.exists():
        raise argparse.ArgumentTypeError(f"no such file or folder: {text}")
    if p.is_file() and p.suffix.lower() != ".bag":
        raise argparse.ArgumentTypeError(f"{text} is not a ROS bag: expected a ROS 1 .bag file or a ROS 2 bag folder")
    if p.is_dir() and not (p / "metadata.yaml").is_file():
        raise argparse.ArgumentTypeError(f"{text} is a folder without metadata.yaml, not a ROS 2 bag")
    return p


def cmd_collect(args) -> int:
    from ..data.collect import check_output, write_collected
    from ..plant.factory import parse_plant_args

    # Before any work: a record too long, an --out that is a folder or holds a user's file (not our dataset).
    check_sizes(args, {"--duration": LIMITS["record_s"]})
    out = check_output(Path(args.out), force=args.force)
    if args.from_bag is not None:
        return _collect_from_bag(args, out)
    from ..data.collect import collect_dataset

    plant_kwargs = {}
    if args.latency is not None:
        plant_kwargs["latency"] = args.latency
    ds = collect_dataset(args.duration, args.seed, noise_std=args.noise_std, plant_kwargs=plant_kwargs,
                         plant=args.plant, plant_args=parse_plant_args(args.plant_arg),
                         progress=not args.no_progress, capability=True)
    write_collected(out, ds, force=args.force)
    print(f"wrote {out}: {len(ds)} rows, {len(ds) * TS:.1f} s, seed {args.seed}; {_range_summary(ds)}")
    from ..data.capability import BoatCapability

    print(f"capability: {BoatCapability.from_dict(ds.meta['capability']).describe()}")
    if args.plot:
        from ..data.figures import plot_dataset

        t1 = min(float(ds.t[-1]), float(ds.t[0]) + args.plot_window) if args.plot_window else None
        plot_dataset(ds, args.plot, t1=t1)
        print(f"wrote {args.plot}")
    return 0


def _collect_from_bag(args, out: Path) -> int:
    """`collect --from-bag FILE`: a recorded ROS bag (ROS 1 .bag or ROS 2 folder) to a dataset."""
    from ..data.bags import BagConfig, read_bag
    from ..data.collect import write_collected

    from ..data.capability import capability_from_data

    cfg = BagConfig(odom_topic=args.odom_topic, pose_topic=args.pose_topic, cmd_topic=args.cmd_topic)
    ds = read_bag(args.from_bag, cfg)
    ds.meta["capability"] = capability_from_data(ds).to_dict()  # a recorded boat: what the record shows
    write_collected(out, ds, force=args.force)
    src = ds.meta["commands"]["topic"]
    print(f"wrote {out}: {len(ds)} rows, {len(ds) * TS:.1f} s from {args.from_bag} "
          f"(commands {src if isinstance(src, str) else ' + '.join(src)}, odometry {cfg.odom_topic}); "
          f"{_range_summary(ds)}")
    return 0


def cmd_dataset_check(args) -> int:
    import sys

    from ..data.dataset import check_dataset

    ds, report = check_dataset(args.file)  # a record that cannot identify a model: ExcitationError (exit 2)
    meta = ds.meta or {}
    extra = [f"{key} {meta[key]}" for key in ("seed", "noise_std") if key in meta]
    if isinstance(meta.get("plant"), dict) and "class" in meta["plant"]:
        extra.append(f"plant {meta['plant']['class'].rsplit('.', 1)[-1]}")
    if not meta:
        extra.append("no sidecar")
    tau = ds.tau
    print(f"{args.file}: OK, {len(ds)} rows, t = {ds.t[0]:.1f} ... {ds.t[-1]:.1f} s"
          + (f" ({', '.join(extra)})" if extra else "")
          + f"; F_left [{tau[:, 0].min():.2f}, {tau[:, 0].max():.2f}] N, "
            f"F_right [{tau[:, 1].min():.2f}, {tau[:, 1].max():.2f}] N; {_range_summary(ds)}")
    for w in report.warnings:
        print(f"usv-nmpc: warning: {args.file}: {w}", file=sys.stderr)
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "collect", help="excite the plant with a random event sequence and write a dataset (thesis 4.2)",
        description="Run a plant (the built-in Heron by default, or --plant) on a seeded event-based thrust "
                    "sequence (sinusoids, chirps, "
                    "constants, breaks), synchronize odometry onto the command stamps, and write CSV + JSON "
                    "sidecar. The same seed gives a byte-identical file.")
    p.add_argument("--duration", type=positive_float, default=764.1,
                   help="record length [s]; rows = round(duration / 0.1) (default 764.1, the thesis training set; "
                        "the thesis validation set is 180)")
    p.add_argument("--seed", type=seed, default=0, help="seed of excitation and plant noise (default 0)")
    p.add_argument("--out", required=True, type=output_csv,
                   help="output CSV path (sidecar written next to it as .json)")
    add_force(p)
    add_allow_large(p)
    p.add_argument("--noise-std", type=nonneg_float, default=0.0,
                   help="std of Gaussian odometry noise on u, v, r (default 0; thesis 4.5.3 uses 0.1)")
    p.add_argument("--latency", type=nonneg_float, default=None,
                   help="actuation latency of the plant [s] (default: the plant's, 0.05 s)")
    add_plant(p, "the boat to excite")
    p.add_argument("--plot", default=None, metavar="PNG", help="also save a snapshot figure (thesis Fig. 4.3 style)")
    p.add_argument("--plot-window", type=positive_float, default=150.0, metavar="S",
                   help="length of the plotted window from the start [s] (default 150)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    b = p.add_argument_group("from a recorded ROS bag (needs the 'ros' extra)")
    b.add_argument("--from-bag", default=None, metavar="BAG", type=_bag_path,
                   help="read commands and odometry from a ROS 1 .bag or ROS 2 bag folder instead of running the "
                        "plant (commands resampled to 10 Hz by zero-order hold; see docs/ros.md)")
    b.add_argument("--odom-topic", default="/odometry/base", help="nav_msgs/Odometry body-frame topic of the bag")
    b.add_argument("--pose-topic", default=None,
                   help="nav_msgs/Odometry topic for the pose (default: the pose of --odom-topic)")
    b.add_argument("--cmd-topic", default=None,
                   help="heron_msgs/Drive topic (default /cmd_drive if present, else /heron/thrusters/{1,0}/input)")
    p.set_defaults(func=cmd_collect)

    d = subparsers.add_parser("dataset", help="inspect dataset files")
    dsub = d.add_subparsers(dest="dataset_command", metavar="ACTION", required=True)
    c = dsub.add_parser("check", aliases=["inspect"], help="validate a dataset CSV and print a summary")
    c.add_argument("file", type=existing_file, help="dataset CSV")
    c.set_defaults(func=cmd_dataset_check)


__all__ = ["register"]
