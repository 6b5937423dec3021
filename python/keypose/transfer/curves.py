"""Learning curves: the success of each training run's kept checkpoints against gradient steps
and CPU-hours (docs/policy.md), from the training records beside the checkpoints and the
episode logs of `keypose eval`.

A record (``run.json``, :func:`keypose.policy.training.write_training_record`) names the sha256
of every weight file the run kept; every episode row names the sha256 of the policy it ran. The
two are joined on that hash, so neither file names nor folder layout matter, and a log of other
weights can never be counted for a run.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np

from .report import format_number, grasp_summary, read_logs

_KEPT = re.compile(r"\.e(\d+)\.kpw$")


def learning_curves(records, logs) -> list[dict]:
    """One curve per (training record, task, robot, method) that has evaluated checkpoints:
    ``points`` of epoch, step, CPU-hours (wall seconds x PyTorch threads, so an upper bound on
    a busy machine), validation loss, episodes, success rate and the failure classes
    (:func:`keypose.transfer.report.grasp_summary`), in epoch order."""
    by_policy: dict = {}
    for row in read_logs(logs):
        if row.get("policy_sha256"):
            by_policy.setdefault(row["policy_sha256"], []).append(row)
    curves = []
    for path in sorted(Path(p) for p in records):
        record = json.loads(path.read_text())
        history = {h["epoch"]: h for h in record["history"]}
        threads = record["machine"]["torch_threads"]
        cells: dict = {}
        for name, sha in record["weights"].items():
            kept = _KEPT.search(name)
            if not kept or int(kept.group(1)) not in history:
                continue
            epoch = int(kept.group(1))
            for row in by_policy.get(sha, []):
                cells.setdefault((row["task"], row["robot"], row["method"]), {}).setdefault(epoch, []).append(row)
        for (task, robot, method), by_epoch in sorted(cells.items()):
            points = [
                {
                    "epoch": e,
                    "step": history[e]["step"],
                    "cpu_hours": history[e]["seconds"] * threads / 3600.0,
                    "valid_loss": history[e]["valid_loss"],
                    "episodes": len(rows),
                    "success": float(np.mean([r["success"] for r in rows])),
                    "grasp": grasp_summary(rows),
                }
                for e, rows in sorted(by_epoch.items())
            ]
            curves.append(
                {
                    "record": path.name,
                    "kind": record["kind"],
                    "seed": record["train_config"]["seed"],
                    "task": task,
                    "robot": robot,
                    "method": method,
                    "precision": record["train_config"].get("precision", "fp32"),
                    "obs_norm": record["train_config"].get("obs_norm", "minmax"),
                    "machine": record["machine"],
                    "points": points,
                }
            )
    return curves


def plot_curves(curves: list[dict], path) -> Path:
    """Success against gradient steps (left) and CPU-hours (right), one row per task, one line
    per run and method (DP dashed, KP solid)."""
    from ..plotting import _pyplot, save_figure

    plt = _pyplot()
    tasks = sorted({c["task"] for c in curves})
    fig, axes = plt.subplots(len(tasks), 2, figsize=(9.0, 3.0 * len(tasks)), squeeze=False, sharey=True)
    for row, task in enumerate(tasks):
        for curve in (c for c in curves if c["task"] == task):
            label = f"{curve['method'].upper()} {curve['robot']} seed {curve['seed']}"
            style = "--" if curve["method"] == "dp" else "-"
            for col, key in enumerate(("step", "cpu_hours")):
                x = [p[key] / (1000.0 if key == "step" else 1.0) for p in curve["points"]]
                axes[row, col].plot(x, [100 * p["success"] for p in curve["points"]], style, marker="o", label=label)
        for col, name in enumerate(("gradient steps (thousands)", "CPU-hours")):
            ax = axes[row, col]
            ax.set_xlabel(name)
            ax.set_ylim(0, 100)
            ax.grid(alpha=0.3)
            ax.set_title(task)
        axes[row, 0].set_ylabel("success (%)")
        axes[row, 0].legend(fontsize=7)
    fig.tight_layout()
    out = save_figure(fig, path, dpi=120)
    plt.close(fig)
    return out


def markdown_curves(curves: list[dict]) -> str:
    """Two Markdown tables of the curves: success per checkpoint, and the failure classes."""
    lines = [
        "| task | robot | method | seed | epoch | steps | CPU-hours | held-out loss | success |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for c in curves:
        for p in c["points"]:
            lines.append(
                f"| {c['task']} | {c['robot']} | {c['method'].upper()} | {c['seed']} | {p['epoch']} | "
                f"{p['step']:,} | {p['cpu_hours']:.2f} | {p['valid_loss']:.4f} | "
                f"{round(p['success'] * p['episodes'])} / {p['episodes']} |"
            )
    lines += [
        "",
        "| method | epoch | closed | offset from the handle (cm) | angle to the handle (deg) | first lift (step) | "
        "max abs normalised obs |",
        "|---|---|---|---|---|---|---|",
    ]
    for c in curves:
        for p in c["points"]:
            g = p["grasp"]
            if g:
                lines.append(
                    f"| {c['method'].upper()} | {p['epoch']} | {100 * g['closed']:.0f} % | "
                    f"{format_number(g['close_offset'], 100)} | {format_number(g['close_angle_deg'])} | "
                    f"{format_number(g['lift_step'], digits=0)} | {format_number(g['max_abs_obs'], digits=2)} |"
                )
    return "\n".join(lines) + "\n"
