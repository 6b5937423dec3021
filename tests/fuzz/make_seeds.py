"""Writes the seed corpora of the fuzz harnesses (tests/fuzz/corpus/<harness>/): small valid
inputs made by the package's own writers, so that the fuzzers start from files that pass the
first checks. Rerun after a format change:

    .venv/bin/python tests/fuzz/make_seeds.py
"""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ARM = HERE.parent / "cpp" / "data" / "reach_arm.xml"


def label_seed(demo: dict, authors: bool) -> bytes:
    """A demo in fuzz_label's layout: frames (u16), flags (u8: 1 authors, 2 command), then
    per frame the position, quaternion, finger joints and command as float64."""
    frames = len(demo["eef_pos"])
    rows = np.hstack([demo["eef_pos"], demo["eef_quat"], demo["gripper_qpos"], demo["gripper_command"][:, None]])
    return struct.pack("<HB", frames - 1, (1 if authors else 0) | 2) + rows.astype("<f8").tobytes()


def main() -> None:
    import keypose.reach as reach
    from keypose.predictor import write_weight_file
    from keypose.sim.synthetic import make_synthetic_demo

    out = {name: HERE / "corpus" / name for name in ("weights", "map", "label")}
    for folder in out.values():
        folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(0)
    write_weight_file(
        out["weights"] / "tiny.kpw",
        {"model": "seed", "architecture": {"width": 4}},
        {"a.weight": rng.normal(size=(4, 3)).astype(np.float32), "a.bias": rng.normal(size=4).astype(np.float32)},
    )
    write_weight_file(out["weights"] / "empty.kpw", {"model": "seed"}, {})
    m = reach.build(
        model=reach.RobotModel(ARM),
        resolution=0.25,
        orientation_steps=1,
        samples=5_000,
        ik_rounds=1,
        seed=1,
        threads=1,
        progress=False,
    )
    m.save(out["map"] / "arm.kpreach")
    for i, kind in enumerate(("pick_place", "regrasp")):
        demo = make_synthetic_demo(np.random.default_rng(i), kind=kind)
        (out["label"] / f"{kind}.bin").write_bytes(label_seed(demo, authors=False))
        (out["label"] / f"{kind}_authors.bin").write_bytes(label_seed(demo, authors=True))
    for name, folder in out.items():
        files = sorted(folder.iterdir())
        print(f"{name}: {len(files)} seeds, {sum(f.stat().st_size for f in files):,} bytes")


if __name__ == "__main__":
    main()
