"""`keypose reach build|info|plot|evaluate`: reachability maps (docs/reach.md)."""

from __future__ import annotations

import argparse
import json
import os
import time


def register(subparsers) -> None:
    from .. import reach

    p = subparsers.add_parser(
        "reach",
        help="build, inspect and plot reachability maps",
        description="Reachability maps of Panda, Kinova3 and UR5e in the Can and Square arenas (docs/reach.md).",
    )
    sub = p.add_subparsers(dest="reach_command", metavar="SUBCOMMAND")
    sub.required = True

    b = sub.add_parser(
        "build",
        help="build a map and write it to a file",
        description="Build the map of a robot in a task arena (or of any MJCF with --mjcf) and write it atomically.",
    )
    b.add_argument("--robot", help="Panda, Kinova3 or UR5e")
    b.add_argument("--task", help="can or square: the arena that places the robot")
    b.add_argument(
        "--gripper", default=None, help="'panda' (default, every arm) or 'default' (the robot's own gripper)"
    )
    b.add_argument(
        "--mjcf",
        default=None,
        help="build from this MJCF instead (site and joints from its <custom> section, or --site/--joints)",
    )
    b.add_argument("--site", default=None, help="site name for --mjcf")
    b.add_argument("--joints", default=None, help="comma-separated arm joints for --mjcf")
    b.add_argument("-o", "--output", required=True, help="map file to write")
    b.add_argument(
        "--resolution",
        type=float,
        default=reach.BUILD_DEFAULTS["resolution"],
        help=f"voxel edge, m ({reach.BUILD_DEFAULTS['resolution']})",
    )
    b.add_argument(
        "--orientation-steps",
        type=int,
        default=reach.BUILD_DEFAULTS["orientation_steps"],
        help="orientation grid steps per axis n; 4 n^3 bins (8: 2048 bins of at most 19.4 degrees)",
    )
    b.add_argument(
        "--samples", type=int, default=None, help=f"FK samples of phase 1 ({reach.BUILD_DEFAULTS['samples']:,})"
    )
    b.add_argument(
        "--ik-rounds", type=int, default=None, help=f"IK frontier rounds ({reach.BUILD_DEFAULTS['ik_rounds']})"
    )
    b.add_argument(
        "--bounds",
        type=float,
        nargs=6,
        default=None,
        metavar=("X0", "Y0", "Z0", "X1", "Y1", "Z1"),
        help="workspace box, m (default: the arena's table top to 0.5 m above)",
    )
    b.add_argument("--seed", type=int, default=0)
    b.add_argument("--threads", type=int, default=0, help="OpenMP threads (default: all cores)")
    b.add_argument("--quiet", action="store_true", help="no progress bars")
    b.set_defaults(func=run_build)

    i = sub.add_parser("info", help="print a map's header and coverage statistics")
    i.add_argument("map", help="map file")
    i.add_argument("--json", action="store_true", help="print JSON")
    i.set_defaults(func=run_info)

    pl = sub.add_parser("plot", help="draw a horizontal slice of a map over the table")
    pl.add_argument("map", help="map file")
    pl.add_argument("-o", "--output", default=None, help="image to write (default: MAP with the suffix .png)")
    pl.add_argument(
        "--z", type=float, default=None, help="height of the slice, m (default: the second layer above the table)"
    )
    pl.add_argument(
        "--kind",
        choices=("coverage", "topdown"),
        default="coverage",
        help="share of all orientation bins, or of top-down bins, reachable",
    )
    pl.set_defaults(func=run_plot)

    e = sub.add_parser(
        "evaluate",
        help="measure a map against careful IK on random poses",
        description="Accuracy, precision, recall and false-positive rate of a "
        "map against a careful multi-start IK (collision-checked) on "
        "random poses in the map's box.",
    )
    e.add_argument("map", help="map file")
    e.add_argument("--poses", type=int, default=20000)
    e.add_argument("--orientations", choices=("uniform", "topdown"), default="uniform")
    e.add_argument("--restarts", type=int, default=64, help="IK restarts per pose (64)")
    e.add_argument("--seed", type=int, default=0)
    e.add_argument(
        "--demos",
        default=None,
        help="instead of random poses: the site poses at the ground-truth events of "
        "these scripted demos (robomimic HDF5), and their perturbations",
    )
    e.add_argument(
        "--perturbations",
        type=int,
        default=2,
        help="with --demos: perturbed copies per event pose (+-3 cm per axis, +-20 degrees about z; default 2)",
    )
    e.add_argument("--mjcf", default=None, help="robot model (default: composed from robosuite)")
    e.add_argument("--json", default=None, help="also write the report to this JSON file")
    e.add_argument("--quiet", action="store_true")
    e.set_defaults(func=run_evaluate)


def run_build(args: argparse.Namespace) -> int:
    from .. import reach

    options = {}
    if args.samples is not None:
        options["samples"] = args.samples
    if args.ik_rounds is not None:
        options["ik_rounds"] = args.ik_rounds
    if args.mjcf:
        joints = [j for j in (args.joints or "").split(",") if j]
        model = reach.RobotModel(args.mjcf, site=args.site, joints=joints or None)
    else:
        if not args.robot or not args.task:
            raise reach.ReachModelError("reach build needs --robot and --task (or --mjcf)")
        if not args.quiet:
            print(f"composing the {args.robot} model in the {args.task} arena from robosuite")
        model = reach.RobotModel.from_robot(args.robot, args.task, gripper=args.gripper)
    start = time.perf_counter()
    result = reach.build(
        model=model,
        resolution=args.resolution,
        orientation_steps=args.orientation_steps,
        bounds=args.bounds,
        threads=args.threads,
        seed=args.seed,
        progress=not args.quiet,
        output=args.output,
        **options,
    )
    elapsed = time.perf_counter() - start
    info = result.info()
    print(
        f"{result.robot} / {result.task} ({result.gripper}): {info['reachable_cells']} of "
        f"{info['cells']} cells reachable ({100 * info['reachable_share']:.1f} %), "
        f"built in {elapsed:.1f} s"
    )
    for phase in result.phases:
        print(
            f"  {phase['name']:<12} {phase['work']:>10} items  {phase['reached']:>9} reached  {phase['seconds']:6.1f} s"
        )
    print(f"wrote {args.output}")
    return 0


def run_info(args: argparse.Namespace) -> int:
    from .. import reach

    info = reach.load(args.map).info()
    if args.json:
        print(json.dumps(info, indent=2, sort_keys=True))
        return 0
    lo, hi = info["bounds"]
    print(f"{args.map}: reachability map, format version 1")
    print(f"  robot {info['robot']}, gripper {info['gripper']}, task {info['task']}, site {info['site']}")
    bx, by, bz, *quat = info["base_pose"]
    print(f"  base at ({bx:.3f}, {by:.3f}, {bz:.3f}) m, quaternion xyzw ({', '.join(f'{v:.3f}' for v in quat)})")
    print(
        f"  grid {info['dims'][0]} x {info['dims'][1]} x {info['dims'][2]} voxels of "
        f"{info['resolution']:.3f} m over x {lo[0]:.2f}..{hi[0]:.2f}, y {lo[1]:.2f}..{hi[1]:.2f}, "
        f"z {lo[2]:.2f}..{hi[2]:.2f} m"
    )
    print(
        f"  orientations: {info['orientation_scheme']}, n = {info['orientation_n']}, "
        f"{info['orientation_bins']} bins, radius at most "
        f"{info['max_bin_radius'] * 57.29577951308232:.1f} deg (mean "
        f"{info['mean_bin_radius'] * 57.29577951308232:.1f})"
    )
    print(
        f"  reachable: {info['reachable_cells']} of {info['cells']} cells "
        f"({100 * info['reachable_share']:.1f} %); voxels with any reachable orientation "
        f"{info['voxels_with_any_reachable']} of {info['voxels']}; top-down coverage "
        f"{100 * info['topdown_coverage']:.1f} %"
    )
    layers = ", ".join(f"{100 * v:.0f}" for v in info["voxel_coverage_by_layer"])
    print(f"  coverage by layer (bottom up, %): {layers}")
    print(
        f"  built with seed {info['seed']}, {info['fk_samples']} FK samples, "
        f"{info['ik_rounds']} IK rounds, in {info['build_seconds']:.1f} s"
    )
    return 0


def run_plot(args: argparse.Namespace) -> int:
    from .. import reach

    output = args.output or os.path.splitext(args.map)[0] + ".png"
    reach.plot(reach.load(args.map), z=args.z, kind=args.kind, output=output)
    print(f"wrote {output}")
    return 0


def run_evaluate(args: argparse.Namespace) -> int:
    from .. import reach

    reach_map = reach.load(args.map)
    model = reach.RobotModel(args.mjcf) if args.mjcf else None
    if args.poses < 1:
        raise reach.ReachError(f"--poses must be positive, got {args.poses}")
    if args.perturbations < 0:
        raise reach.ReachError(f"--perturbations must be >= 0, got {args.perturbations}")
    if args.demos:
        pos, quat = reach.event_poses(args.demos)
        sets = {"events": (pos, quat)}
        if args.perturbations:
            sets["perturbed"] = reach.perturb_poses(pos, quat, args.perturbations, seed=args.seed)
        report = {
            name: reach.evaluate_poses(
                reach_map, p, q, model, restarts=args.restarts, seed=args.seed + 1, progress=not args.quiet
            )
            for name, (p, q) in sets.items()
        }
    else:
        report = {
            f"random ({args.orientations})": reach.evaluate(
                reach_map,
                model,
                poses=args.poses,
                seed=args.seed,
                orientations=args.orientations,
                restarts=args.restarts,
                progress=not args.quiet,
            )
        }
    for name, r in report.items():
        print(reach.evaluation_text(name, r))
    if args.json:
        from ..outputs import write_text

        write_text(args.json, json.dumps(report, indent=2, sort_keys=True) + "\n")
        print(f"wrote {args.json}")
    return 0
