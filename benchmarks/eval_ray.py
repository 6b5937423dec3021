"""`keypose eval --backend ray` on a local Ray instance against the local-process backend.

Trains nothing: it takes the given policy (a DP weight file, e.g. from `keypose train policy`),
runs the same few short episodes on both backends and checks that they are the same episodes
with the same outcomes, printing each backend's wall time. Ray is an optional extra
(`pip install 'keypose[ray]'`); the test suite leaves it out because a local Ray instance takes
minutes to start on a loaded 2-core machine.

    python benchmarks/eval_ray.py --policy can_dp.kpw [--episodes 4] [--max-steps 40]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

from keypose.transfer.evaluate import EvalSpec, evaluate


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--policy", required=True, help="a DP policy weight file")
    parser.add_argument("--task", default="can")
    parser.add_argument("--episodes", type=int, default=4)
    parser.add_argument("--max-steps", type=int, default=40)
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    spec = EvalSpec(task=args.task, robot="Panda", method="dp", policy=args.policy, max_steps=args.max_steps)
    rows, seconds = {}, {}
    with tempfile.TemporaryDirectory() as tmp:
        for backend in ("ray", "local"):
            out = Path(tmp) / f"{backend}.jsonl"
            t0 = time.perf_counter()
            evaluate(spec, args.episodes, out, workers=args.workers, backend=backend, progress=False)
            seconds[backend] = time.perf_counter() - t0
            rows[backend] = sorted(
                (json.loads(line) for line in out.read_text().splitlines()), key=lambda r: r["episode"]
            )
    same = all(
        (a["env_seed"], a["success"], a["steps"]) == (b["env_seed"], b["success"], b["steps"])
        for a, b in zip(rows["ray"], rows["local"])
    )
    print(
        f"{args.episodes} episodes of {args.max_steps} steps, {args.workers} workers: ray {seconds['ray']:.1f} s, "
        f"local processes {seconds['local']:.1f} s; same episodes and outcomes: {same}"
    )
    return 0 if same else 1


if __name__ == "__main__":
    raise SystemExit(main())
