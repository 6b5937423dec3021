"""Quality of a trained predictor on held-out demos (docs/predictor_quality.md).

For every evaluated step (every ``stride``-th step of each validation demo) the C++ engine
samples ``candidates`` keyposes; against the labelled next keypose we measure

* stage accuracy: the stage head's argmax equals the labelled stage;
* position error (cm): |p_candidate - p_label|;
* rotation error (degrees): the geodesic angle between the rotations of the candidate (its
  6-D rotation orthonormalised by Gram-Schmidt) and of the label;

each for the **best of N** candidates (the smallest error among the N, taken separately for
position and for rotation), for the **most confident** candidate, and as the mean over all
candidates.

Square insertion modes: at pre-insertion states (the nut held, the next keypose the one
where the nut meets the peg: stage ``insertion_stage``, 2 for the shipped workflow) every
candidate is assigned the insertion mode whose handle heading is nearest to the nut heading
the candidate implies: nut heading = candidate gripper heading + (nut heading - gripper
heading) of the current observation (the nut does not turn in the hand). Headings are the
world-xy angle of the rotation's x axis. The count of distinct modes among the N candidates
is reported per state, with the same classifier applied to the labelled keypose as a check.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import KeyposeError
from ..geometry import heading, quat_to_matrix, r6d_to_matrix, rotation_angle_deg, wrap
from ..layout import EEF_QUAT, OBJECT_QUAT, POS, R6D
from ..progress import iterate

#: Handle headings (radians) of the Square insertion modes (keypose.sim.modes.SQUARE_MODES).
SQUARE_MODE_HEADINGS = {0: math.pi, 1: 0.5 * math.pi, 2: -0.5 * math.pi}


def classify_modes(candidate_rot: np.ndarray, obs: np.ndarray) -> np.ndarray:
    """Insertion mode (0, 1, 2) of each candidate rotation (..., N, 3, 3) given its
    observation (..., 23): nearest handle heading to the implied nut heading."""
    nut = quat_to_matrix(obs[..., OBJECT_QUAT])
    eef = quat_to_matrix(obs[..., EEF_QUAT])
    offset = wrap(heading(nut) - heading(eef))
    implied = wrap(heading(candidate_rot) + offset[..., None])
    modes = np.array(sorted(SQUARE_MODE_HEADINGS))
    targets = np.array([SQUARE_MODE_HEADINGS[m] for m in modes])
    dist = np.abs(wrap(implied[..., None] - targets))
    return modes[np.argmin(dist, axis=-1)]


@dataclass
class Assessment:
    metrics: dict
    per_state: dict

    def to_json(self) -> str:
        return json.dumps(self.metrics, indent=2)

    def table(self) -> str:
        m = self.metrics
        lines = [
            f"{m['states']} states of {m['demos']} held-out demos, {m['candidates']} candidates each "
            f"(weights {Path(m['weights']).name})",
            f"  stage accuracy             {m['stage_accuracy']:.3f}",
            f"  {'':26} {'position (cm)':>14} {'rotation (deg)':>15}",
        ]
        for key, name in (("best", "best of N"), ("top", "most confident"), ("mean", "mean over N")):
            lines.append(f"  {name:<26} {m[f'pos_{key}_cm']:>14.2f} {m[f'rot_{key}_deg']:>15.2f}")
        lines.append(
            f"  {'median best / top':<26} {m['pos_best_cm_median']:>6.2f} / {m['pos_top_cm_median']:<6.2f}"
            f" {m['rot_best_deg_median']:>6.2f} / {m['rot_top_deg_median']:.2f}"
        )
        if "modes" in m:
            mm = m["modes"]
            lines.append(
                f"  Square, {mm['states']} pre-insertion states of {mm['demos']} demos "
                f"(label classifier check: {mm['label_mode_accuracy']:.3f}):"
            )
            dist = ", ".join(f"{k} modes: {v:.3f}" for k, v in mm["distinct_modes_fraction"].items())
            lines.append(f"    distinct modes among candidates: mean {mm['distinct_modes_mean']:.2f} ({dist})")
            lines.append(
                f"    demo's own mode among candidates: {mm['own_mode_covered']:.3f}; "
                f"early window (first quarter): mean {mm['early_distinct_modes_mean']:.2f}"
            )
            lines.append(
                "    candidate share per mode: "
                + ", ".join(f"{k}: {v:.3f}" for k, v in mm["candidate_mode_share"].items())
            )
        return "\n".join(lines)


def split_demos(predictor, data, split: str = "valid") -> list[str]:
    """The demos of `data` (a :class:`TrainingData`) in `split` of `predictor`'s training run:
    "valid" (the validation demos recorded in the weight file, else the dataset's), "train"
    (likewise) or "all"."""
    if split not in ("valid", "train", "all"):
        raise KeyposeError(f"split must be valid, train or all, got {split!r}")
    if split == "all":
        return list(data.demos)
    recorded = predictor.header.get("training", {}).get(f"{split}_demos")
    if recorded:
        return [n for n in recorded if n in data.demos]
    return data.valid if split == "valid" else data.train


def assess_predictor(
    weights: str | Path,
    labels: str | Path,
    dataset: str | Path | None = None,
    *,
    candidates: int = 24,
    seed: int = 0,
    stride: int = 1,
    split: str = "valid",
    insertion_stage: int | None = None,
    check_hash: bool = True,
    progress: bool = False,
    demos: list[str] | None = None,
) -> Assessment:
    """Measures a weight file on the held-out demos of a label file (see the module docstring).

    ``split``: "valid" (the training run's validation demos recorded in the weight file, else
    the dataset's mask/valid), "train" (its training demos, e.g. to choose the confidence
    noise level without touching the held-out ones) or "all". ``insertion_stage``: the stage of pre-insertion
    states (default: the stage of the ``interact`` event of the workflow, when the demos carry
    an ``insertion_mode``)."""
    from .dataset import load_training_data
    from .engine import Predictor

    predictor = Predictor(weights)
    data = load_training_data(labels, dataset, check_hash=check_hash)
    in_split = split_demos(predictor, data, split)  # also checks `split`
    names = list(demos) if demos is not None else in_split
    if not names:
        raise KeyposeError(f"{labels}: no demos to assess in split {split!r}")
    if insertion_stage is None:
        insertion_stage = _interact_stage(labels)

    rows = {
        k: []
        for k in (
            "demo",
            "step",
            "stage",
            "stage_pred",
            "pos_err",
            "rot_err",
            "conf",
            "modes",
            "label_mode",
            "own_mode",
            "frac",
        )
    }
    for name in iterate(names, enabled=progress, desc="assess", unit="demo"):
        d = data.demos[name]
        steps = np.arange(0, len(d), max(1, stride))
        out = predictor.sample(d.obs[steps], candidates=candidates, seed=seed + _stable_hash(name))
        label = d.next_keypose[steps]
        pos_err = np.linalg.norm(out.keyposes[..., POS] - label[:, None, POS], axis=-1) * 100.0
        r_cand = r6d_to_matrix(out.keyposes[..., R6D].astype(np.float64))
        r_label = r6d_to_matrix(label[:, R6D])
        rot_err = rotation_angle_deg(r_cand, r_label[:, None])
        rows["demo"] += [name] * len(steps)
        rows["step"].append(steps)
        rows["stage"].append(d.stage[steps])
        rows["stage_pred"].append(out.stage)
        rows["pos_err"].append(pos_err)
        rows["rot_err"].append(rot_err)
        rows["conf"].append(out.confidence)
        mode = d.attrs.get("insertion_mode")
        if insertion_stage is not None and mode is None:
            # Rows of a demo without a recorded mode are kept aligned and left out (mode -1).
            rows["modes"].append(np.full((len(steps), r_cand.shape[1]), -1))
            rows["label_mode"].append(np.full(len(steps), -1))
            rows["own_mode"].append(np.full(len(steps), -1))
            rows["frac"].append(np.full(len(steps), np.nan))
        elif insertion_stage is not None:
            rows["modes"].append(classify_modes(r_cand, d.obs[steps]))
            rows["label_mode"].append(classify_modes(r_label[:, None], d.obs[steps])[:, 0])
            rows["own_mode"].append(np.full(len(steps), int(mode)))
            in_stage = np.flatnonzero(d.stage == insertion_stage)
            frac = np.full(len(steps), np.nan)
            if len(in_stage):
                frac = (steps - in_stage[0]) / max(1, len(in_stage))
            rows["frac"].append(frac)

    stage = np.concatenate(rows["stage"])
    stage_pred = np.concatenate(rows["stage_pred"])
    pos = np.concatenate(rows["pos_err"])
    rot = np.concatenate(rows["rot_err"])
    conf = np.concatenate(rows["conf"])
    top = np.argmax(conf, axis=1)
    idx = np.arange(len(top))
    metrics = {
        "weights": str(weights),
        "labels": str(labels),
        "demos": len(names),
        "states": int(len(stage)),
        "candidates": candidates,
        "seed": seed,
        "stride": stride,
        "stage_accuracy": float((stage == stage_pred).mean()),
        "pos_best_cm": float(pos.min(1).mean()),
        "pos_top_cm": float(pos[idx, top].mean()),
        "pos_mean_cm": float(pos.mean()),
        "rot_best_deg": float(rot.min(1).mean()),
        "rot_top_deg": float(rot[idx, top].mean()),
        "rot_mean_deg": float(rot.mean()),
        "pos_best_cm_median": float(np.median(pos.min(1))),
        "pos_top_cm_median": float(np.median(pos[idx, top])),
        "rot_best_deg_median": float(np.median(rot.min(1))),
        "rot_top_deg_median": float(np.median(rot[idx, top])),
        "stage_accuracy_per_stage": {int(s): float((stage_pred[stage == s] == s).mean()) for s in np.unique(stage)},
        "pos_top_cm_per_stage": {int(s): float(pos[idx, top][stage == s].mean()) for s in np.unique(stage)},
    }
    if rows["modes"]:
        modes = np.concatenate(rows["modes"])
        label_mode = np.concatenate(rows["label_mode"])
        own = np.concatenate(rows["own_mode"])
        frac = np.concatenate(rows["frac"])
        sel = (stage == insertion_stage) & (own >= 0)
        demo_arr = np.array(rows["demo"])
        if sel.any():
            m = modes[sel]
            distinct = np.array([len(np.unique(r)) for r in m])
            early = sel & (frac < 0.25)
            early_distinct = np.array([len(np.unique(r)) for r in modes[early]]) if early.any() else np.array([np.nan])
            metrics["modes"] = {
                "insertion_stage": int(insertion_stage),
                "states": int(sel.sum()),
                "demos": int(len(np.unique(demo_arr[sel]))),
                "label_mode_accuracy": float((label_mode[sel] == own[sel]).mean()),
                "distinct_modes_mean": float(distinct.mean()),
                "distinct_modes_fraction": {str(k): float((distinct == k).mean()) for k in (1, 2, 3)},
                "own_mode_covered": float(np.mean([o in r for o, r in zip(own[sel], m)])),
                "top_is_own_mode": float((m[np.arange(len(m)), top[sel]] == own[sel]).mean()),
                "early_distinct_modes_mean": float(np.nanmean(early_distinct)),
                "candidate_mode_share": {str(k): float((m == k).mean()) for k in (0, 1, 2)},
                "demo_mode_share": {str(k): float((own[sel] == k).mean()) for k in (0, 1, 2)},
            }
    per_state = {
        "demo": rows["demo"],
        "stage": stage,
        "stage_pred": stage_pred,
        "pos_err": pos,
        "rot_err": rot,
        "confidence": conf,
    }
    return Assessment(metrics, per_state)


def _stable_hash(name: str) -> int:
    import zlib

    return zlib.crc32(name.encode()) & 0x7FFFFFFF


def _interact_stage(labels: str | Path) -> int | None:
    """Index of the first ``interact`` event in the label file's workflow (None without one)."""
    from ..labelfile import read_labels

    lab = read_labels(labels)
    for demo in lab["demos"].values():
        types = [e["primitive"] for e in demo["events"]]
        if "interact" in types:
            return types.index("interact")
    return None
