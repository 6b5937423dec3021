"""The transfer experiment's report from its episode logs: the Table II analogue, the filter's
acceptance per arm, failure modes, planning time and a bar chart (docs/transfer.md).

Everything here reads the JSON lines that :func:`keypose.transfer.evaluate.evaluate` writes, one
file per (task, robot, method, seed, checkpoint), so the report can be rebuilt from the logs
alone, on any machine.
"""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path

import numpy as np

from .rollout import METHODS, OUTCOMES

#: The paper's Table II (success rates, %: mean over 3 seeds x 3 checkpoints x 50 episodes),
#: shown beside the measured cells.
PAPER_TABLE = {
    ("can", "Panda"): {"dp": 98.7, "kp": 100.0, "kp+reach": 98.9},
    ("can", "Kinova3"): {"dp": 91.1, "kp": 84.7, "kp+reach": 84.3},
    ("can", "UR5e"): {"dp": 96.0, "kp": 89.1, "kp+reach": 91.3},
    ("square", "Panda"): {"dp": 86.2, "kp": 84.2, "kp+reach": 87.3},
    ("square", "Kinova3"): {"dp": 22.0, "kp": 18.7, "kp+reach": 24.2},
    ("square", "UR5e"): {"dp": 73.8, "kp": 75.8, "kp+reach": 82.9},
}


def read_logs(paths) -> list[dict]:
    """Every episode of the given JSON-lines logs, each tagged with its log's name."""
    rows = []
    for path in paths:
        path = Path(path)
        for line in path.read_text().splitlines():
            if line.strip():
                row = json.loads(line)
                row["log"] = path.stem
                rows.append(row)
    return rows


def summarise(rows: list[dict]) -> dict:
    """Per (task, robot, method): success mean and standard deviation over the checkpoints
    (logs), episodes, outcome counts, mean object lift, filter acceptance and fallback rate
    (KP+Reach methods), projections, and the planning time (predictor, filter, policy) as a
    share of the simulation time."""
    cells: dict = {}
    for r in rows:
        cells.setdefault((r["task"], r["robot"], r["method"]), []).append(r)
    out = {}
    for key, episodes in cells.items():
        by_log: dict = {}
        for r in episodes:
            by_log.setdefault(r["log"], []).append(r["success"])
        rates = [float(np.mean(v)) for v in by_log.values()]
        seconds = {k: sum(r["seconds"][k] for r in episodes) for k in ("predictor", "filter", "policy", "simulation")}
        acceptance = [r["acceptance"] for r in episodes if r.get("acceptance") is not None]
        fallback = [r["fallback_rate"] for r in episodes if r.get("fallback_rate") is not None]
        projected = [r["projected"] for r in episodes if r.get("projected") is not None]
        outcomes = Counter(r.get("outcome") or ("success" if r["success"] else "unknown") for r in episodes)
        out[key] = {
            "mean": float(np.mean(rates)),
            "std": float(np.std(rates)),
            "checkpoints": len(rates),
            "episodes": len(episodes),
            "outcomes": {o: outcomes.get(o, 0) for o in OUTCOMES},
            "object_lift": float(np.mean([r.get("object_lift", 0.0) for r in episodes])),
            "acceptance": float(np.mean(acceptance)) if acceptance else None,
            "fallback": float(np.mean(fallback)) if fallback else None,
            "projected_per_episode": float(np.mean(projected)) if projected else None,
            "planning_share": (seconds["predictor"] + seconds["filter"] + seconds["policy"])
            / max(seconds["simulation"], 1e-9),
            "grasp": grasp_summary(episodes),
        }
    return out


def _median(values) -> float | None:
    values = [v for v in values if v is not None]
    return float(np.median(values)) if values else None


def grasp_summary(episodes: list[dict]) -> dict:
    """The failure classes of a cell from its episodes' grasp facts (GraspProbe): the share of
    episodes whose fingers closed, the medians of the closing point's offset from the grasp
    point (m) and angle to the handle (degrees), of the first lift's step and of the largest
    absolute normalised observation; per outcome, the same medians."""

    def medians(rows):
        facts = [r.get("grasp") or {} for r in rows]
        return {
            "episodes": len(rows),
            "closed": float(np.mean([f.get("close_step") is not None for f in facts])) if rows else None,
            "close_offset": _median(f.get("close_offset") for f in facts),
            "close_angle_deg": _median(f.get("close_angle_deg") for f in facts),
            "lift_step": _median(f.get("lift_step") for f in facts),
            "max_abs_obs": _median(f.get("max_abs_obs") for f in facts),
        }

    if not any(r.get("grasp") for r in episodes):  # logs written before the probe existed
        return {}
    out = medians(episodes)
    out["by_outcome"] = {o: medians([r for r in episodes if r.get("outcome") == o]) for o in OUTCOMES}
    return out


def _methods(table: dict) -> list[str]:
    present = {m for _, _, m in table}
    return [m for m in METHODS if m in present]


def _groups(table: dict) -> list[tuple[str, str]]:
    """(task, robot) pairs, the source arm first."""
    order = ("Panda", "UR5e", "Kinova3")
    return sorted({(t, r) for t, r, _ in table}, key=lambda k: (k[0], order.index(k[1]) if k[1] in order else 9))


def markdown(table: dict) -> str:
    """The report's tables in Markdown: success (mean +- std over checkpoints, in %), the
    filter per arm, failure modes and planning time."""
    methods = _methods(table)
    groups = _groups(table)
    lines = [
        "| task | robot | " + " | ".join(methods) + " | paper DP / KP / KP+Reach |",
        "|---|---|" + "---|" * (len(methods) + 1),
    ]
    for task, robot in groups:
        cells = []
        for m in methods:
            c = table.get((task, robot, m))
            cells.append(
                "-"
                if c is None
                else f"{100 * c['mean']:.1f} +- {100 * c['std']:.1f} ({c['checkpoints']} x {c['episodes'] // max(1, c['checkpoints'])})"
            )
        paper = PAPER_TABLE.get((task, robot), {})
        paper_text = " / ".join(f"{v:.1f}" for v in paper.values()) or "-"
        lines.append(f"| {task} | {robot} | " + " | ".join(cells) + f" | {paper_text} |")
    lines += [
        "",
        "| task | robot | method | acceptance | fallback | projections / episode |",
        "|---|---|---|---|---|---|",
    ]
    for (task, robot, m), c in sorted(table.items()):
        if c["acceptance"] is None:
            continue
        proj = "-" if c["projected_per_episode"] is None else f"{c['projected_per_episode']:.1f}"
        lines.append(
            f"| {task} | {robot} | {m} | {100 * c['acceptance']:.1f} % | {100 * c['fallback']:.1f} % | {proj} |"
        )
    lines += [
        "",
        "| task | robot | method | " + " | ".join(OUTCOMES) + " | mean lift (cm) | planning / simulation |",
        "|---|---|---|" + "---|" * (len(OUTCOMES) + 2),
    ]
    for (task, robot, m), c in sorted(table.items()):
        counts = " | ".join(str(c["outcomes"][o]) for o in OUTCOMES)
        lines.append(
            f"| {task} | {robot} | {m} | {counts} | {100 * c['object_lift']:.1f} | {100 * c['planning_share']:.1f} % |"
        )
    grasp = [(k, c["grasp"]) for k, c in sorted(table.items()) if c.get("grasp")]
    if grasp:
        lines += [
            "",
            "| task | robot | method | outcome | episodes | closed | close offset (cm) | "
            "angle to handle (deg) | first lift (step) | max abs normalised obs |",
            "|---|---|---|---|---|---|---|---|---|---|",
        ]
        for (task, robot, m), g in grasp:
            for outcome, f in [("all", g)] + list(g["by_outcome"].items()):
                if not f["episodes"]:
                    continue
                lines.append(
                    f"| {task} | {robot} | {m} | {outcome} | {f['episodes']} | {100 * f['closed']:.0f} % | "
                    f"{format_number(f['close_offset'], 100)} | {format_number(f['close_angle_deg'])} | "
                    f"{format_number(f['lift_step'], digits=0)} | {format_number(f['max_abs_obs'])} |"
                )
    return "\n".join(lines) + "\n"


def format_number(value, scale: float = 1.0, digits: int = 1) -> str:
    """``value`` x ``scale`` with ``digits`` decimals for a table; "-" for a missing value."""
    return "-" if value is None else f"{scale * value:.{digits}f}"


def plot(table: dict, path) -> Path:
    """Bar chart: success per (task, robot), one bar per method, error bars = std over
    checkpoints."""
    from ..plotting import _pyplot, save_figure

    plt = _pyplot()
    methods = _methods(table)
    groups = _groups(table)
    fig, ax = plt.subplots(figsize=(min(10.0, max(6.0, 1.5 * len(groups))), 3.4))
    width = 0.8 / max(1, len(methods))
    for j, m in enumerate(methods):
        x = np.arange(len(groups)) + (j - (len(methods) - 1) / 2) * width
        mean = [100 * table[(t, r, m)]["mean"] if (t, r, m) in table else np.nan for t, r in groups]
        std = [100 * table[(t, r, m)]["std"] if (t, r, m) in table else 0 for t, r in groups]
        ax.bar(x, mean, width, yerr=std, capsize=3, label=m.upper().replace("+", " + "))
    ax.set_xticks(np.arange(len(groups)), [f"{t}\n{r}" for t, r in groups])
    ax.set_ylabel("success (%)")
    ax.set_ylim(0, 100)
    ax.legend(fontsize=8, ncol=len(methods))
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    out = save_figure(fig, path, dpi=120)
    plt.close(fig)
    return out
