"""How often each matching mode labels demos correctly, on demos whose ground truth is known.

    .venv/bin/python benchmarks/matching_accuracy.py square_retry.hdf5 square_clean.hdf5 \
        --task square --reference square_clean.hdf5:demo_0

A demo counts as labelled correctly when it is not flagged and its grasp and release are within
``--tolerance`` frames (default 3) of the ground truth: the first ``gt_grasp`` and the last
``gt_release`` attribute of the demo (scripted simulator demos, ``keypose demos``; synthetic
demos, ``keypose.sim.synthetic``): the frames in which the gripper command switched. The default
command snap labels those frames; the authors' labeller marks the last frame before the fingers
move, the same frame when the fingers follow the command one frame late.

Workflows: the task's shipped workflow, and with ``--reference FILE:DEMO`` the workflow a perfect
VLM would read off that demo (its ground-truth frames), which is how the paper's pipeline runs:
one demo analysed, the workflow applied to all. Modes: the authors' labeller exactly
(``AUTHORS_REFERENCE``), aligned (the default) and aligned with cues switched off (ablations).
Prints a Markdown table.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import h5py
import numpy as np

import keypose
from keypose.config import AUTHORS_REFERENCE
from keypose.workflow import Workflow

MODES = {
    "authors (reference mode)": dict(AUTHORS_REFERENCE),
    "aligned (default)": dict(matching="aligned"),
    "aligned, no empty-closing cue": dict(matching="aligned", align_empty_cost=0.0),
    "aligned, no gripper-state cue": dict(matching="aligned", align_state_cost=0.0),
    "aligned, timing only": dict(matching="aligned", align_empty_cost=0.0, align_state_cost=0.0),
}


def truth(path: Path) -> dict[str, dict]:
    out = {}
    with h5py.File(path, "r") as f:
        for name in f["data"]:
            attrs = f["data"][name].attrs
            out[name] = {key: np.asarray(attrs[key]) for key in attrs if key.startswith("gt_")}
    return out


def reference_workflow(spec: str, task: str) -> Workflow:
    """The workflow of a perfect VLM on one demo: its ground-truth frames."""
    path, _, demo = spec.rpartition(":")
    with h5py.File(path, "r") as f:
        attrs = f["data"][demo].attrs
        n = int(attrs["num_samples"])
        gt = {
            k: [int(v) for v in np.atleast_1d(attrs[f"gt_{k}"])]
            for k in ("grasp", "detach", "interact", "release", "land")
        }
    thing = "nut" if task == "square" else "can"
    target = "peg" if task == "square" else "bin"
    first = [[["robot", thing], "grasp", gt["grasp"][0]], [[thing, "table"], "detach", gt["detach"][0]]]
    second = [[[thing, target], "interact", gt["interact"][0]]] if gt["interact"] else []
    second.append([["robot", thing], "release", gt["release"][-1]])
    document = {
        "meta": {"task": task, "reference_length": n},
        "subtask1": {"interaction": {"connections": first}},
        "subtask2": {
            "interaction": {"connections": second},
            "result": {"connections": [[[thing, target], "land", gt["land"][-1]]]},
        },
    }
    return Workflow.from_document(document, where=spec)


def score(result, answers: dict, tolerance: int) -> dict:
    counts = dict(demos=0, grasp=0, release=0, correct=0, flagged=0, noted=0)
    for demo in result:
        gt = answers[demo.name]
        frames = {}
        for event in demo.events:
            frames.setdefault(event.primitive, event.frame)
            if event.primitive == "release":
                frames["release"] = event.frame  # the last release
        grasp_ok = "grasp" in frames and abs(frames["grasp"] - int(gt["gt_grasp"][0])) <= tolerance
        # A demo that ends holding has no release: the sentinel on its last frame stands in.
        expected = int(gt["gt_release"][-1]) if len(gt["gt_release"]) else demo.num_frames - 1
        release_ok = "release" in frames and abs(frames["release"] - expected) <= tolerance
        counts["demos"] += 1
        counts["grasp"] += grasp_ok
        counts["release"] += release_ok
        counts["flagged"] += not demo.ok
        counts["noted"] += bool(demo.notes)
        counts["correct"] += grasp_ok and release_ok and demo.ok
    return counts


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("datasets", nargs="+", type=Path)
    parser.add_argument("--task", default="square", choices=("square", "can"))
    parser.add_argument(
        "--reference", default=None, metavar="FILE:DEMO", help="also use the ground-truth workflow of this demo"
    )
    parser.add_argument("--tolerance", type=int, default=3)
    args = parser.parse_args(argv)
    workflows = {"shipped": keypose.shipped_workflow(args.task)}
    if args.reference:
        workflows[f"ground truth of {args.reference.split('/')[-1]}"] = reference_workflow(args.reference, args.task)
    print("| dataset | workflow | mode | correct | grasp ok | release ok | flagged | noted |")
    print("|---|---|---|---|---|---|---|---|")
    for dataset in args.datasets:
        answers = truth(dataset)
        for wname, workflow in workflows.items():
            for mode, overrides in MODES.items():
                config = keypose.preset(args.task, **overrides)
                result = keypose.label(dataset, task=args.task, workflow=workflow, config=config, progress=False)
                c = score(result, answers, args.tolerance)
                n = c["demos"]
                print(
                    f"| {dataset.name} ({n}) | {wname} | {mode} | "
                    f"{c['correct']}/{n} = {c['correct'] / n:.2f} | {c['grasp']}/{n} | "
                    f"{c['release']}/{n} | {c['flagged']} | {c['noted']} |"
                )
    sys.stdout.flush()
    return 0


if __name__ == "__main__":
    sys.exit(main())
