"""Reachability benchmarks and the accuracy report (benchmarks/README.md, docs/reach.md).

    python benchmarks/bench_reach.py build     [--robots ...] [--tasks ...] [--out DIR]
    python benchmarks/bench_reach.py query     [--map FILE] [--poses N] [--demos FILE.hdf5]
    python benchmarks/bench_reach.py accuracy  --map FILE [--poses 20000] [--orientations ...]
    python benchmarks/bench_reach.py demos     --map FILE --demos FILE.hdf5
    python benchmarks/bench_reach.py resolution --robot Panda --task square [--poses 4000]
    python benchmarks/bench_reach.py modes     --map Kinova3_square.kpreach --demos square.hdf5
    python benchmarks/bench_reach.py screens   --map FILE --demos FILE.hdf5 [--rounds 3]

``build`` times a default build per robot and task (wall and CPU seconds: the machine may be
shared). ``query`` measures the batched query from Python on one thread. ``accuracy`` compares a
map with the careful-IK ground truth on random poses. ``demos`` checks the keyposes (site poses
at the ground-truth event frames) and all frames of scripted demos against a map.
``resolution`` measures the error that snapping a pose to its cell centre causes, which bounds
the accuracy of any cell-lookup map at that resolution. ``modes`` explains a map's answers on
scripted Square demos per insertion mode and event: truly reachable (careful IK with
collisions), reachable when collisions are ignored, the distance from the base, and reachable
after the projection of ``kp+reach+project`` (a tilt, turn or shift of the pose).
``screens`` times the exact rule with and without its screens (blocked and out-of-reach poses
answered without IK), alternating, on 24 perturbed keyposes per call, counts what each screen
answers and checks that the answers are the same.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import time

import numpy as np

import keypose.reach as reach


def cpu_seconds() -> float:
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def cmd_build(args) -> dict:
    os.makedirs(args.out, exist_ok=True)
    results = []
    for task in args.tasks:
        for robot in args.robots:
            model = reach.RobotModel.from_robot(robot, task, gripper=args.gripper)
            wall, cpu = time.perf_counter(), cpu_seconds()
            m = reach.build(
                model=model,
                threads=args.threads,
                progress=False,
                output=os.path.join(args.out, f"{robot}_{task}.kpreach"),
            )
            wall, cpu = time.perf_counter() - wall, cpu_seconds() - cpu
            info = m.info()
            load = os.getloadavg()[0]
            row = {
                "robot": robot,
                "task": task,
                "wall_s": wall,
                "cpu_s": cpu,
                "load_avg_1min": load,
                "cells": info["cells"],
                "reachable_share": info["reachable_share"],
                "phases": m.phases,
            }
            results.append(row)
            print(
                f"{robot:8s} {task:7s} build {wall:6.1f} s wall, {cpu:6.1f} s CPU "
                f"(load {load:.1f}); {info['cells']} cells, "
                f"{100 * info['reachable_share']:.1f} % reachable",
                flush=True,
            )
    return {"build": results}


def uniform_poses(bounds, n, seed):
    return reach.sample_poses(bounds, n, seed=seed, orientations="uniform")


def perturbed_keyposes(demos) -> tuple[np.ndarray, np.ndarray]:
    """The perturbed set of docs/reach.md section 8: two perturbations (seed 0) of each event
    pose of the demos, a proxy for the predictor's candidates."""
    return reach.perturb_poses(*reach.event_poses(demos), 2, seed=0)


def cmd_query(args) -> dict:
    if args.map:
        m = reach.load(args.map)
    else:
        model = reach.RobotModel.from_robot("Panda", "square")
        m = reach.build(model=model, progress=False)
    pos, quat = uniform_poses(m.bounds, args.poses, 1)
    out = {}
    for name, options in (("lookup", {"rule": "any"}), ("interpolated", {"interpolate": True})):
        best = best_cpu = 1e300
        for _ in range(5):
            start, cpu = time.perf_counter(), time.thread_time()
            m.query(pos, quat, **options)
            best_cpu = min(best_cpu, time.thread_time() - cpu)
            best = min(best, time.perf_counter() - start)
        out[name] = {"poses_per_cpu_second": args.poses / best_cpu, "poses_per_wall_second": args.poses / best}
        print(
            f"{name:13s} {args.poses / best_cpu / 1e6:7.2f} M poses per CPU second from Python "
            f"({best_cpu / args.poses * 1e9:.1f} ns/pose; wall {args.poses / best / 1e6:.2f} "
            f"M/s; {args.poses} poses, best of 5)"
        )
    # The transfer loop's call: 24 candidates.
    start = time.perf_counter()
    for _ in range(2000):
        m.query(pos[:24], quat[:24], interpolate=True)
    out["24_interpolated_us"] = (time.perf_counter() - start) / 2000 * 1e6
    print(f"24 poses interpolated: {out['24_interpolated_us']:.1f} us per call (Python overhead included)")
    if args.demos:
        # The exact rule where the transfer asks it: 24 perturbed keyposes per call (the
        # predictor's candidates), on one thread, CPU time of this thread.
        p, q = perturbed_keyposes(args.demos)
        calls = len(p) // 24
        m.model  # load the arm before timing (the first exact query would)
        cpu = time.thread_time()
        for i in range(calls):
            m.query(p[24 * i : 24 * i + 24], q[24 * i : 24 * i + 24])
        out["24_exact_us"] = (time.thread_time() - cpu) / calls * 1e6
        cpu = time.thread_time()
        for i in range(calls):
            m.query(p[24 * i : 24 * i + 24], q[24 * i : 24 * i + 24], rule="any")
        out["24_lookup_us"] = (time.thread_time() - cpu) / calls * 1e6
        print(
            f"24 perturbed keyposes: exact {out['24_exact_us']:.0f} us, lookup "
            f"{out['24_lookup_us']:.1f} us per call (CPU time, {calls} calls)"
        )
    return {"query": out}


def cmd_accuracy(args) -> dict:
    m = reach.load(args.map)
    model = reach.RobotModel(args.mjcf) if args.mjcf else None
    reports = []
    for orientations in args.orientations:
        r = reach.evaluate(
            m,
            model,
            poses=args.poses,
            seed=args.seed,
            orientations=orientations,
            restarts=args.restarts,
            progress=not args.quiet,
        )
        reports.append(r)
        print(reach.evaluation_text(f"random ({orientations})", r), flush=True)
    return {"accuracy": reports}


def cmd_demos(args) -> dict:
    import h5py

    m = reach.load(args.map)
    all_pos, all_quat = [], []
    with h5py.File(args.demos, "r") as f:
        for name in f["data"]:
            all_pos.append(f["data"][name]["obs/robot0_eef_pos"][()])
            all_quat.append(f["data"][name]["obs/robot0_eef_quat_site"][()])
    out = {}
    for label, (p, q) in (
        ("keyposes", reach.event_poses(args.demos)),
        ("all frames", (np.concatenate(all_pos), np.concatenate(all_quat))),
    ):
        lo, hi = m.bounds
        inside = np.all((p >= lo) & (p < hi), axis=1)
        row = {"poses": int(len(p)), "inside_map": int(inside.sum())}
        for name, options in reach.QUERY_MODES.items():
            ok, _ = m.query(p[inside], q[inside], **options)
            row[name] = float(ok.mean()) if len(ok) else float("nan")
        out[label] = row
        print(
            f"{m.robot} {m.task} {label}: {row['inside_map']} of {row['poses']} poses inside "
            f"the map; reachable: " + ", ".join(f"{name} {100 * row[name]:.2f} %" for name in reach.QUERY_MODES)
        )
    return {"demos": out}


def cmd_resolution(args) -> dict:
    model = reach.RobotModel.from_robot(args.robot, args.task)
    bounds = model.bounds
    pos, quat = uniform_poses(bounds, args.poses, args.seed)
    truth = model.ground_truth(pos, quat, restarts=args.restarts, seed=1)
    rows = []
    for res, n in ((0.05, 8), (0.05, 12), (0.025, 8), (0.025, 16), (0.0125, 16)):
        centres = reach.orientation_grid(n)["centres"]
        snap_pos = bounds[0] + (np.floor((pos - bounds[0]) / res) + 0.5) * res
        snap_quat = centres[reach.orientation_bins(quat, n=n)]
        snapped = model.ground_truth(snap_pos, snap_quat, restarts=args.restarts, seed=1)
        c = reach.confusion(truth, snapped)
        rows.append({"resolution": res, "orientation_n": n, **c})
        print(
            f"res {res:.4f} m, n {n:2d} ({4 * n**3:5d} bins): a perfect lookup map scores "
            f"acc {100 * c['accuracy']:.2f} %, fpr {100 * c['false_positive_rate']:.2f} %",
            flush=True,
        )
    return {"resolution": rows}


def cmd_modes(args) -> dict:
    import h5py

    from keypose.transfer.filter import projection_offsets

    m = reach.load(args.map)
    model = m.model
    rows = []
    with h5py.File(args.demos, "r") as f:
        for name in f["data"]:
            demo = f["data"][name]
            pos = demo["obs/robot0_eef_pos"][()]
            quat = demo["obs/robot0_eef_quat_site"][()]
            for key, value in demo.attrs.items():
                if key.startswith("gt_") and key != "gt_missed_grasp":
                    for t in np.atleast_1d(value):
                        rows.append((int(demo.attrs.get("insertion_mode", -1)), key[3:], pos[int(t)], quat[int(t)]))
    modes = np.array([r[0] for r in rows])
    events = np.array([r[1] for r in rows])
    pos = np.stack([r[2] for r in rows])
    quat = np.stack([r[3] for r in rows])
    truth = model.ground_truth(pos, quat, restarts=args.restarts, seed=1)
    free, _ = model.ik(pos, quat, restarts=args.restarts, seed=2, check_collision=False)
    distance = np.linalg.norm(pos - m.base_pose[:3], axis=1)
    # Projection: any tilt / turn / shift of the pose that the exact rule calls reachable.
    from scipy.spatial.transform import Rotation

    rot, shift = projection_offsets()
    site_r = Rotation.from_quat(quat).as_matrix()
    projected = np.zeros(len(pos), bool)
    for i in range(len(pos)):
        trial_q = Rotation.from_matrix(rot @ site_r[i]).as_quat()
        projected[i] = m.query(pos[i] + shift, trial_q)[0].any()
    out = []
    print(f"{m.robot} {m.task}: {len(pos)} event poses of {args.demos}")
    print(
        "| insertion mode | event | poses | reachable | without collisions | distance from base (m) | after projection |"
    )
    print("|---|---|---|---|---|---|---|")
    for mode in sorted(set(modes)):
        for event in ("grasp", "detach", "interact", "release", "land"):
            sel = (modes == mode) & (events == event)
            if not sel.any():
                continue
            row = {
                "mode": int(mode),
                "event": event,
                "poses": int(sel.sum()),
                "reachable": float(truth[sel].mean()),
                "without_collisions": float(free[sel].mean()),
                "distance_median": float(np.median(distance[sel])),
                "projected": float(projected[sel].mean()),
            }
            out.append(row)
            print(
                f"| {mode} | {event} | {row['poses']} | {100 * row['reachable']:.0f} % | "
                f"{100 * row['without_collisions']:.0f} % | {row['distance_median']:.2f} | "
                f"{100 * row['projected']:.0f} % |"
            )
    return {"modes": out}


def cmd_screens(args) -> dict:
    m = reach.ReachMap.load(args.map)
    pos, quat = perturbed_keyposes(args.demos)
    calls = len(pos) // 24
    m.model  # load the arm before timing
    times = {True: [], False: []}
    answers = {}
    for _ in range(args.rounds):
        for screens in (False, True):
            cpu = time.thread_time()
            got = [
                m.query(
                    pos[24 * i : 24 * i + 24], quat[24 * i : 24 * i + 24], blocked_check=screens, reach_check=screens
                )[0]
                for i in range(calls)
            ]
            times[screens].append((time.thread_time() - cpu) / calls * 1e6)
            answers[screens] = np.concatenate(got)
    far, blocked = m.model.screen(pos[: 24 * calls], quat[: 24 * calls])
    reachable = answers[True]
    out = {
        "poses": int(24 * calls),
        "unreachable": int((~reachable).sum()),
        "out_of_reach": int(far.sum()),
        "blocked": int(blocked.sum()),
        "either": int((far | blocked).sum()),
        "screened_but_reachable": int(((far | blocked) & reachable).sum()),
        "same_answers": bool(np.array_equal(answers[True], answers[False])),
        "us_per_24_without": float(np.median(times[False])),
        "us_per_24_with": float(np.median(times[True])),
        "ratio": float(np.median(np.array(times[False]) / np.array(times[True]))),
    }
    print(
        f"{args.map}: {out['poses']} perturbed keyposes, {out['unreachable']} unreachable; screened "
        f"{out['either']} (out of reach {out['out_of_reach']}, blocked {out['blocked']}), "
        f"{out['screened_but_reachable']} of them reachable; same answers: {out['same_answers']}; "
        f"24 per call {out['us_per_24_without']:.0f} us without, {out['us_per_24_with']:.0f} us with "
        f"(ratio {out['ratio']:.2f}; CPU time, one thread)"
    )
    return {"screens": out}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    b = sub.add_parser("build")
    b.add_argument("--robots", nargs="+", default=list(reach.ROBOTS))
    b.add_argument("--tasks", nargs="+", default=["square", "can"])
    b.add_argument("--gripper", default=None)
    b.add_argument("--threads", type=int, default=0)
    b.add_argument("--out", default="out/reach")
    q = sub.add_parser("query")
    q.add_argument("--map", default=None)
    q.add_argument("--poses", type=int, default=2_000_000)
    q.add_argument("--demos", default=None, help="also time the exact rule on 24 perturbed event poses per call")
    a = sub.add_parser("accuracy")
    a.add_argument("--map", required=True)
    a.add_argument("--mjcf", default=None)
    a.add_argument("--poses", type=int, default=20000)
    a.add_argument("--orientations", nargs="+", default=["uniform", "topdown"])
    a.add_argument("--restarts", type=int, default=64)
    a.add_argument("--seed", type=int, default=0)
    a.add_argument("--quiet", action="store_true")
    d = sub.add_parser("demos")
    d.add_argument("--map", required=True)
    d.add_argument("--demos", required=True)
    r = sub.add_parser("resolution")
    r.add_argument("--robot", default="Panda")
    r.add_argument("--task", default="square")
    r.add_argument("--poses", type=int, default=4000)
    r.add_argument("--restarts", type=int, default=64)
    r.add_argument("--seed", type=int, default=0)
    mo = sub.add_parser("modes")
    mo.add_argument("--map", required=True)
    mo.add_argument("--demos", required=True)
    mo.add_argument("--restarts", type=int, default=64)
    sc = sub.add_parser("screens")
    sc.add_argument("--map", required=True)
    sc.add_argument("--demos", required=True)
    sc.add_argument("--rounds", type=int, default=3)
    for p in (b, q, a, d, r, mo, sc):
        p.add_argument("--json", default=None, help="also write the results here")
    args = parser.parse_args(argv)
    result = {
        "build": cmd_build,
        "query": cmd_query,
        "accuracy": cmd_accuracy,
        "demos": cmd_demos,
        "resolution": cmd_resolution,
        "modes": cmd_modes,
        "screens": cmd_screens,
    }[args.command](args)
    if args.json:
        with open(args.json, "w") as handle:
            json.dump(result, handle, indent=2, sort_keys=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
