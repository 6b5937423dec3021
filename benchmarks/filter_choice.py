"""What the reachability filter changes, off line: on the held-out states of Panda demos, the
predictor's 24 candidates are filtered with each arm's map, and the candidate the filter
chooses is compared with the most confident one (what KP takes) and with the labelled next
keypose (what the Panda demonstrator did).

Per arm and stage: how often the labelled keypose and the most confident candidate are
reachable by the map, the fallback rate, how often the filter's choice differs from the most
confident candidate, and for those states the position / rotation error to the label of each
how many of the choices lie closer to the label than the most confident candidate, or more
than 5 cm farther, and the median distance between the two.

    python benchmarks/filter_choice.py --labels runs/transfer/data/can_labels.hdf5 \\
        --predictor runs/transfer/predictor/can.kpw --maps runs/transfer/reach --task can [--stride 4]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from keypose.geometry import keyposes_to_site_poses, r6d_to_matrix, rotation_angle_deg
from keypose.predictor.dataset import load_training_data
from keypose.predictor.engine import Predictor
from keypose.predictor.evaluate import split_demos
from keypose.reach import ReachMap
from keypose.transfer.filter import filter_candidates


def errors(keyposes: np.ndarray, label: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Position (cm) and rotation (degrees) error of keyposes (B, 11) to the labels (B, 11)."""
    pos = np.linalg.norm(keyposes[:, :3] - label[:, :3], axis=-1) * 100.0
    rot = rotation_angle_deg(r6d_to_matrix(keyposes[:, 3:9]), r6d_to_matrix(label[:, 3:9]))
    return pos, rot


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--labels", required=True)
    parser.add_argument("--predictor", required=True, help="predictor weight file (its valid demos are used)")
    parser.add_argument("--maps", required=True, help="folder of ROBOT_TASK.kpreach maps")
    parser.add_argument("--task", required=True)
    parser.add_argument("--robots", default="Panda,UR5e,Kinova3")
    parser.add_argument("--stride", type=int, default=4)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    predictor = Predictor(args.predictor)
    data = load_training_data(args.labels)
    names = split_demos(predictor, data, "valid")
    obs, label, stage = [], [], []
    for name in names:
        d = data.demos[name]
        steps = np.arange(0, len(d), args.stride)
        obs.append(d.obs[steps])
        label.append(d.next_keypose[steps])
        stage.append(d.stage[steps])
    obs, label, stage = np.concatenate(obs), np.concatenate(label).astype(np.float64), np.concatenate(stage)
    cand = predictor.sample(obs, candidates=24, seed=args.seed)
    keyposes = cand.keyposes.astype(np.float64)
    top = np.argmax(cand.confidence, axis=1)
    rows = np.arange(len(top))
    print(f"{args.task}: {len(names)} held-out demos, {len(obs)} states (every {args.stride}th), 24 candidates\n")
    print(
        "| robot | stage | states | label reachable | top reachable | fallback | choice != top "
        "| top error (cm / deg) | choice error (cm / deg) | closer / > 5 cm farther | choice to top (cm) |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for robot in args.robots.split(","):
        reach_map = ReachMap.load(Path(args.maps) / f"{robot}_{args.task}.kpreach")
        result = filter_candidates(keyposes, cand.confidence, reach_map)
        pos, quat = keyposes_to_site_poses(label[:, None], "PandaGripper")
        label_reachable = reach_map.query(pos[:, 0], quat[:, 0], rule="exact")[0].astype(bool)
        chosen = result.chosen
        changed = chosen != top
        top_err = errors(keyposes[rows, top], label)
        choice_err = errors(keyposes[rows, chosen], label)
        apart = np.linalg.norm(keyposes[rows, chosen, :3] - keyposes[rows, top, :3], axis=-1) * 100.0
        for s in [*np.unique(stage), "all"]:
            m = np.ones(len(stage), bool) if s == "all" else stage == s
            c = m & changed
            te = f"{top_err[0][c].mean():.1f} / {top_err[1][c].mean():.0f}" if c.any() else "-"
            ce = f"{choice_err[0][c].mean():.1f} / {choice_err[1][c].mean():.0f}" if c.any() else "-"
            closer = int((c & (choice_err[0] < top_err[0])).sum())
            farther = int((c & (choice_err[0] > top_err[0] + 5.0)).sum())
            dist = f"{np.median(apart[c]):.1f}" if c.any() else "-"
            print(
                f"| {robot} | {s} | {m.sum()} | {100 * label_reachable[m].mean():.0f} % "
                f"| {100 * result.reachable[rows, top][m].mean():.0f} % | {100 * result.fallback[m].mean():.0f} % "
                f"| {100 * c.sum() / m.sum():.0f} % | {te} | {ce} | {closer} / {farther} | {dist} |"
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
