"""Training data of the keypose predictor, from a label file and its source dataset.

Per step of every unflagged demo: the 23-D observation
``object(14) + robot0_eef_pos(3) + robot0_eef_quat(4, xyzw) + robot0_gripper_qpos(2)`` read
from the robomimic dataset, and the labelled next keypose (11-D) and stage index read from the
label file. Both are normalised per dimension to [-1, 1] by min-max: the keyposes with the
label file's normaliser, the observations with statistics of the training demos.

Finding the dataset: pass its path, or leave it out and the file named by the label file's
``source_file`` attribute is looked for in the label file's directory. Its SHA-256 must equal
the label file's ``source_sha256`` (``check_hash=False`` skips the check).

Split by demo: the dataset's ``mask/valid`` when present (the robomimic convention), else a
seeded draw of ``valid_fraction`` of the demos.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..datasets import dataset_sha256, open_dataset
from ..errors import DatasetError
from ..labelfile import read_labels
from ..layout import KEYPOSE_DIM, OBS_DIM, OBS_KEYS
from ..lerobot import is_lerobot_dataset
from ..lerobot.labelled_copy import labelled_copy_label_file
from ..nn import MinMax
from ..robomimic import file_sha256

#: Observation channels whose range is below this keep scale 1 (the small-range guard).
OBS_MIN_RANGE = 1e-4


@dataclass
class DemoSteps:
    """One demo's training rows (raw, not normalised) and its dataset attributes."""

    name: str
    obs: np.ndarray  # (T, 23)
    next_keypose: np.ndarray  # (T, 11)
    stage: np.ndarray  # (T,) int64
    keyposes: np.ndarray  # (K, 11)
    attrs: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.stage)


@dataclass
class TrainingData:
    labels_path: Path
    dataset_path: Path
    labels_sha256: str
    dataset_sha256: str
    demos: dict[str, DemoSteps]
    train: list[str]
    valid: list[str]
    obs_norm: MinMax
    keypose_norm: MinMax
    num_stages: int
    skipped: dict[str, str]  # demo -> reason it was left out
    #: The column map of a LeRobot source (None: robomimic).
    column_map: dict | None = None

    def rows(self, split: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Normalised observations (n, 23) float32, normalised next keyposes (n, 11) float32
        and stages (n,) int64 of every step of the split ("train", "valid" or "all")."""
        names = {"train": self.train, "valid": self.valid, "all": self.train + self.valid}[split]
        if not names:
            return (np.zeros((0, OBS_DIM), np.float32), np.zeros((0, KEYPOSE_DIM), np.float32), np.zeros(0, np.int64))
        obs = np.concatenate([self.demos[n].obs for n in names])
        kp = np.concatenate([self.demos[n].next_keypose for n in names])
        stage = np.concatenate([self.demos[n].stage for n in names])
        return (
            self.obs_norm.normalise(obs).astype(np.float32),
            self.keypose_norm.normalise(kp).astype(np.float32),
            stage.astype(np.int64),
        )

    def summary(self) -> str:
        n_train = sum(len(self.demos[n]) for n in self.train)
        n_valid = sum(len(self.demos[n]) for n in self.valid)
        lines = [
            f"{self.labels_path.name} + {self.dataset_path.name}: {len(self.train)} train demos "
            f"({n_train} steps), {len(self.valid)} valid demos ({n_valid} steps), "
            f"{self.num_stages} stages"
        ]
        for name, reason in self.skipped.items():
            lines.append(f"  left out {name}: {reason}")
        return "\n".join(lines)


def find_dataset(labels_path: Path, labels: dict, dataset: str | Path | None) -> Path:
    """The source dataset of a label file: `dataset` if given, else the file the label file
    names (``source_file``) in the label file's directory."""
    if dataset is not None:
        path = Path(dataset)
        if not path.exists():
            raise DatasetError(f"{path}: no such dataset file")
        return path
    name = str(labels["attrs"].get("source_file", ""))
    if not name:
        raise DatasetError(f"{labels_path}: the label file names no source dataset; pass the dataset path")
    path = labels_path.parent / name
    if not path.exists():
        raise DatasetError(
            f"{labels_path}: its source dataset {name!r} is not in {labels_path.parent}; pass the dataset path"
        )
    return path


def _column_map(labels: dict) -> dict | None:
    """The column map a label file of a LeRobot dataset records (None for robomimic)."""
    text = str(labels["attrs"].get("column_map", "") or "")
    return json.loads(text) if text else None


def _normaliser_min_range(labels_path: Path) -> float:
    import h5py

    with h5py.File(labels_path, "r") as f:
        return float(f["normaliser"].attrs.get("min_range", 1e-6))


def _read_obs(ds, demo: str) -> np.ndarray:
    parts = []
    for key, width in OBS_KEYS:
        parts.append(ds.read_key(demo, f"obs/{key}", width))  # checked read: names file, demo, key
    lengths = {len(p) for p in parts}
    if len(lengths) != 1:
        raise DatasetError(
            f"{ds.path}: {demo}: observation keys differ in length "
            f"({', '.join(f'{k} {len(p)}' for (k, _), p in zip(OBS_KEYS, parts))})"
        )
    return np.concatenate(parts, axis=1)


def load_training_data(
    labels: str | Path,
    dataset: str | Path | None = None,
    *,
    check_hash: bool = True,
    valid_fraction: float = 0.1,
    seed: int = 0,
    use_mask: bool = True,
) -> TrainingData:
    """Training rows of every unflagged demo of a label file (see the module docstring)."""
    labels_path = Path(labels)
    if not labels_path.exists():
        raise DatasetError(f"{labels_path}: no such label file")
    if is_lerobot_dataset(labels_path):  # a labelled copy: its label file and its frames
        dataset = labels_path if dataset is None else dataset
        labels_path = labelled_copy_label_file(labels_path)
    lab = read_labels(labels_path)
    dataset_path = find_dataset(labels_path, lab, dataset)
    dataset_sha = dataset_sha256(dataset_path)
    expected = str(lab["attrs"].get("source_sha256", ""))
    if check_hash and expected and dataset_sha != expected:
        raise DatasetError(
            f"{dataset_path}: SHA-256 {dataset_sha[:12]}... differs from the one "
            f"{labels_path.name} was labelled from ({expected[:12]}...); pass the "
            f"right dataset, or skip the check (--no-hash-check)"
        )
    if lab["normaliser"] is None:
        raise DatasetError(f"{labels_path}: no normaliser (no demo was labelled)")
    min_range = _normaliser_min_range(labels_path)
    keypose_norm = MinMax(
        np.asarray(lab["normaliser"]["low"], np.float64), np.asarray(lab["normaliser"]["high"], np.float64), min_range
    )
    if keypose_norm.low.shape != (KEYPOSE_DIM,):
        raise DatasetError(
            f"{labels_path}: normaliser/low has shape {keypose_norm.low.shape}, expected ({KEYPOSE_DIM},)"
        )

    demos: dict[str, DemoSteps] = {}
    skipped: dict[str, str] = {}
    column_map = _column_map(lab)
    with open_dataset(dataset_path, column_map) as ds:
        valid_mask = set(ds.mask("valid")) if use_mask else set()
        available = set(ds.demo_names)
        for name, demo in lab["demos"].items():
            if demo["status"] != "ok":
                skipped[name] = "flagged: " + "; ".join(demo["problems"])
                continue
            if "next_keypose" not in demo or len(demo.get("keyposes", [])) == 0:
                skipped[name] = "no keyposes"
                continue
            if name not in available:
                raise DatasetError(f"{dataset_path}: has no demo {name!r}, which {labels_path.name} labels")
            obs = _read_obs(ds, name)
            nk = np.asarray(demo["next_keypose"], np.float64)
            stage = np.asarray(demo["stage"], np.int64)
            if not (len(obs) == len(nk) == len(stage)):
                raise DatasetError(
                    f"{labels_path}: {name}: {len(stage)} labelled steps but "
                    f"{len(obs)} observations in {dataset_path.name}"
                )
            if nk.ndim != 2 or nk.shape[1] != KEYPOSE_DIM:
                raise DatasetError(f"{labels_path}: {name}: next_keypose has shape {nk.shape}")
            bad = ~np.isfinite(obs).all(axis=1) | ~np.isfinite(nk).all(axis=1)
            if bad.any():
                skipped[name] = f"non-finite values at step {int(np.flatnonzero(bad)[0])}"
                continue
            attrs = {k: v for k, v in ds.attrs(name).items() if k != "model_file"}
            demos[name] = DemoSteps(name, obs, nk, stage, np.asarray(demo["keyposes"], np.float64), attrs)
    if not demos:
        raise DatasetError(f"{labels_path}: no usable demo (all flagged or empty)")

    names = list(demos)
    valid = [n for n in names if n in valid_mask]
    if not valid:
        if not 0.0 <= valid_fraction < 1.0:
            raise DatasetError(f"valid_fraction must be in [0, 1), got {valid_fraction}")
        n_valid = int(round(valid_fraction * len(names)))
        if valid_fraction > 0 and len(names) >= 2:
            n_valid = min(max(n_valid, 1), len(names) - 1)
        chosen = set(np.random.default_rng(seed).permutation(len(names))[:n_valid].tolist())
        valid = [n for i, n in enumerate(names) if i in chosen]
    train = [n for n in names if n not in set(valid)]
    if not train:
        raise DatasetError(f"{labels_path}: every usable demo is a validation demo; nothing to train on")
    obs_train = np.concatenate([demos[n].obs for n in train])
    obs_norm = MinMax.fit(obs_train, OBS_MIN_RANGE)
    num_stages = int(max(int(d.stage.max()) for d in demos.values())) + 1
    return TrainingData(
        labels_path,
        dataset_path,
        file_sha256(labels_path),
        dataset_sha,
        demos,
        train,
        valid,
        obs_norm,
        keypose_norm,
        num_stages,
        skipped,
        column_map,
    )
