"""Labelling speed, side by side in one run: the C++ core against the numpy/scipy oracle on the
same demos, against the authors' own labeller (with ``--authors``), and the `keypose label`
command on a 200-demo file with HDF5 I/O included.

    .venv/bin/python benchmarks/bench_label.py [--demos 200] [--repeats 5] \
        [--authors ~/src/Keyframe_detection] [--dataset square.hdf5]

``--authors`` names an unchanged checkout of CQU-finnalweapon/Keyframe_detection (outside this
repository; it is not part of keypose): its ``segment_trajectory_v3`` and ``correct_events_v3``
label each demo in auto mode (as ``gen_dataset.process_single_episode_auto`` does, without
its file reading and with its prints sent to /dev/null), against the core in reference mode
(``rules="authors"``, which gives the same labels) on one thread. ``--dataset`` times
`keypose label` on that file too.

The oracle and the core run in alternating rounds; each round's ratio is the oracle's time over
the best of four core runs beside it, in wall-clock time and in the thread's CPU time (which
leaves out the time slices other processes take on a shared machine).

Prints a markdown table for benchmarks/README.md. Times are wall-clock on this machine; the
ratio is the figure to compare across machines.
"""

from __future__ import annotations

import argparse
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import keypose
from keypose.robomimic import RobomimicDataset
from keypose.sim.synthetic import write_synthetic_dataset

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "python"))
import oracle  # noqa: E402


def per_demo_time(run, count: int) -> tuple[float, float]:
    """Wall-clock and thread CPU seconds per demo of one run over all demos."""
    wall, cpu = time.perf_counter(), time.thread_time()
    run()
    return (time.perf_counter() - wall) / count, (time.thread_time() - cpu) / count


def describe(times: list[float]) -> str:
    mean = statistics.fmean(times)
    spread = statistics.pstdev(times)
    return f"{mean * 1e6:,.1f} µs (± {spread * 1e6:,.1f}, worst {max(times) * 1e6:,.1f})"


def describe_ratios(ratios: list[float]) -> str:
    return f"{statistics.median(ratios):,.0f}x (rounds {min(ratios):,.0f}x-{max(ratios):,.0f}x)"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--demos", type=int, default=200)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--authors", type=Path, default=None, help="a checkout of CQU-finnalweapon/Keyframe_detection")
    parser.add_argument("--dataset", type=Path, default=None, help="also time `keypose label` on this robomimic file")
    args = parser.parse_args()

    with tempfile.TemporaryDirectory() as folder:
        dataset = write_synthetic_dataset(Path(folder) / "bench.hdf5", n_demos=args.demos, seed=0)
        with RobomimicDataset(dataset) as ds:
            demos = [ds.read_demo(name) for name in ds.demo_names]
        frames = [len(d["eef_pos"]) for d in demos]
        config = keypose.preset("square")
        workflow = keypose.shipped_workflow("square")
        events = [(e.primitive, e.subtask, e.frame) for e in workflow.events]

        def run_oracle():
            for demo in demos:
                oracle.oracle_label_demo(demo, config.to_dict(), events, workflow.reference_length)

        def run_core():
            keypose.label_arrays(demos, config=config, workflow=workflow, threads=1)

        def run_core_all_arrays():
            result = keypose.label_arrays(demos, config=config, workflow=workflow, threads=1)
            for demo in result:
                for name in demo.arrays:
                    demo.arrays[name]

        # Rounds alternate the contenders, so that a change in the machine's load slows both;
        # each round's ratio compares the oracle with the best of four core runs beside it.
        run_core()  # warm-up
        oracle_wall, oracle_cpu, core_wall, core_cpu, all_arrays_wall = [], [], [], [], []
        wall_ratios, cpu_ratios = [], []
        for _ in range(args.repeats):
            wall, cpu = per_demo_time(run_oracle, len(demos))
            oracle_wall.append(wall)
            oracle_cpu.append(cpu)
            core = [per_demo_time(run_core, len(demos)) for _ in range(4)]
            core_wall += [w for w, _ in core]
            core_cpu += [c for _, c in core]
            wall_ratios.append(wall / min(w for w, _ in core))
            cpu_ratios.append(cpu / min(c for _, c in core))
            all_arrays_wall += [per_demo_time(run_core_all_arrays, len(demos))[0] for _ in range(4)]

        authors_rows = authors_comparison(args.authors, demos, args.repeats) if args.authors else []
        cli_runs = [(dataset, "square", "synthetic")]
        if args.dataset:
            cli_runs.append((args.dataset, "square" if "square" in args.dataset.name else "can", args.dataset.name))
        cli_times = {}
        for source, task, label in cli_runs:
            cli_times[label] = []
            for _ in range(args.repeats):
                out = Path(folder) / "labels.hdf5"
                start = time.perf_counter()
                subprocess.run(
                    [
                        sys.executable,
                        "-m",
                        "keypose.cli",
                        "label",
                        str(source),
                        "--task",
                        task,
                        "-o",
                        str(out),
                        "--quiet",
                    ],
                    check=True,
                    stdout=subprocess.DEVNULL,
                )
                cli_times[label].append(time.perf_counter() - start)

    print(
        f"machine: {platform.machine()}, {platform.processor() or 'cpu'}, "
        f"python {platform.python_version()}, numpy {np.__version__}"
    )
    print(
        f"{len(demos)} synthetic demos, {min(frames)}-{max(frames)} frames "
        f"(mean {statistics.fmean(frames):.0f}), square preset and shipped workflow, "
        f"{args.repeats} rounds\n"
    )
    print("| what | wall time per demo (mean ± stdev, worst) | thread CPU time per demo |")
    print("|---|---|---|")
    print(f"| numpy/scipy oracle, 1 thread | {describe(oracle_wall)} | {describe(oracle_cpu)} |")
    print(f"| C++ core via keypose.label_arrays, 1 thread | {describe(core_wall)} | {describe(core_cpu)} |")
    print(f"| C++ core, then every array copied to numpy | {describe(all_arrays_wall)} | |")
    print(
        f"| **ratio oracle / C++** (median of the rounds) | **{describe_ratios(wall_ratios)}** | "
        f"**{describe_ratios(cpu_ratios)}** |"
    )
    for row in authors_rows:
        print(row)
    for label, times in cli_times.items():
        print(
            f"\n`keypose label` on the {label} file ({args.demos if label == 'synthetic' else ''}"
            f"{'' if label == 'synthetic' else 'robomimic'} demos), process start and HDF5 I/O "
            f"included: {statistics.fmean(times):.2f} s mean, {max(times):.2f} s worst over "
            f"{len(times)} runs"
        )
    return 0


def authors_comparison(checkout: Path, demos: list[dict], repeats: int) -> list[str]:
    """Table rows: the authors' labeller against the core's reference mode, per demo."""
    import contextlib
    import io

    sys.path.insert(0, str(checkout))
    from src.event_corrector_v3 import correct_events_v3
    from src.trajectory_segmentation_v3 import segment_trajectory_v3

    inputs = [
        (np.concatenate([d["eef_pos"], d["eef_quat"], d["gripper_qpos"]], axis=1), d["gripper_command"]) for d in demos
    ]

    def run_authors():
        with contextlib.redirect_stdout(io.StringIO()):
            for trajectory, command in inputs:
                timelines = segment_trajectory_v3(trajectory, command, task="square")
                events = [
                    {"type": "grasp" if iv.label == "closing" else "release", "frame_idx": iv.start - 1}
                    for iv in timelines["gripper"]
                ]
                correct_events_v3(events, timelines, trajectory[:, :3], trajectory[:, 3:7], task="square")

    config = keypose.preset("square", rules="authors")
    core_config = config.to_dict()

    def run_api():
        keypose.label_arrays(demos, config=config, workflow="auto", threads=1)

    def run_core():
        keypose._core.label_demos(demos, None, 0, core_config, 1)

    run_api()
    authors, api, core, api_ratios, core_ratios = [], [], [], [], []
    for _ in range(repeats):
        wall, _ = per_demo_time(run_authors, len(demos))
        authors.append(wall)
        best_api = min(per_demo_time(run_api, len(demos))[0] for _ in range(4))
        best_core = min(per_demo_time(run_core, len(demos))[0] for _ in range(4))
        api.append(best_api)
        core.append(best_core)
        api_ratios.append(wall / best_api)
        core_ratios.append(wall / best_core)
    return [
        f"| the authors' labeller (their code, auto mode), 1 thread | {describe(authors)} | |",
        f"| reference mode via `keypose.label_arrays` (same labels), 1 thread | {describe(api)} | |",
        f"| reference mode, the core's call alone (`_core.label_demos`), 1 thread | {describe(core)} | |",
        f"| **ratio authors / `label_arrays`** (median of the rounds) | **{describe_ratios(api_ratios)}** | |",
        f"| **ratio authors / core call** (median of the rounds) | **{describe_ratios(core_ratios)}** | |",
    ]


if __name__ == "__main__":
    sys.exit(main())
