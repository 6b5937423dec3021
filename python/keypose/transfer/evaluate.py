"""Evaluation of a method on a target robot: episodes of the closed loop, run in local worker
processes or as Ray tasks, one JSON line per episode (docs/transfer.md, "Evaluation").

The output file is the cache: episodes already in it are not run again, so an interrupted
evaluation continues where it stopped. Episode e starts from :func:`episode_seed` (seed, e),
the same initial state for every method and robot.
"""

from __future__ import annotations

import json
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from ..errors import KeyposeError
from ..progress import progress as progress_bar
from .rollout import METHODS, demo_robot_env

BACKENDS = ("local", "ray")
MAX_STEPS = 400


@dataclass(frozen=True)
class EvalSpec:
    task: str
    robot: str
    method: str
    policy: str
    predictor: str | None = None
    reach: str | None = None
    seed: int = 0
    max_steps: int = MAX_STEPS
    sampler: str = "ddim"
    steps: int = 10
    candidates: int = 24
    gripper: str = "PandaGripper"

    def check(self) -> None:
        from ..policy.engine import SAMPLERS

        if self.sampler not in SAMPLERS:
            raise KeyposeError(f"--sampler must be one of {', '.join(SAMPLERS)}, got {self.sampler!r}")
        if self.steps < 1:
            raise KeyposeError(f"--denoise-steps must be positive, got {self.steps}")
        if self.method not in METHODS:
            raise KeyposeError(f"--method must be one of {', '.join(METHODS)}, got {self.method!r}")
        for name, path in (("policy", self.policy), ("predictor", self.predictor), ("reach", self.reach)):
            if path is not None and not Path(path).is_file():
                raise KeyposeError(f"--{name} {path}: no such file")
        if self.method != "dp" and self.predictor is None:
            raise KeyposeError(f"method {self.method} needs --predictor")
        if self.method.startswith("kp+reach") and self.reach is None:
            raise KeyposeError(f"method {self.method} needs --reach (the target robot's map)")
        if self.max_steps < 1:
            raise KeyposeError(f"--max-steps must be positive, got {self.max_steps}")


_WORKER: dict = {}


def make_planner(spec: EvalSpec):
    """The planner of `spec`: its policy, predictor and map loaded (one thread each)."""
    from ..policy import Policy
    from ..predictor import Predictor
    from ..reach import ReachMap
    from .rollout import Planner

    policy = Policy(spec.policy, threads=1)
    predictor = Predictor(spec.predictor, threads=1) if spec.predictor else None
    reach_map = ReachMap.load(spec.reach) if spec.reach and spec.method.startswith("kp+reach") else None
    return Planner(
        spec.method,
        policy,
        predictor,
        reach_map,
        candidates=spec.candidates,
        sampler=spec.sampler,
        steps=spec.steps,
        gripper=spec.gripper,
    )


def _worker_state(spec: EvalSpec):
    """The environment and planner of this process for `spec`, made once."""
    if _WORKER.get("spec") != spec:
        from ..sim import env as simenv

        planner = make_planner(spec)
        _WORKER.clear()
        _WORKER.update(
            spec=spec,
            env=simenv.make_env(spec.task, spec.robot, spec.gripper),
            planner=planner,
            home_env=demo_robot_env(spec.task, spec.robot, spec.gripper),
        )
    return _WORKER["env"], _WORKER["planner"], _WORKER["home_env"]


def run_one(spec: EvalSpec, episode: int) -> dict:
    """One episode in this process (the unit of work of both backends)."""
    import torch

    from .rollout import run_episode

    torch.set_num_threads(1)
    env, planner, home_env = _worker_state(spec)
    return run_episode(
        env,
        planner,
        task=spec.task,
        robot=spec.robot,
        seed=spec.seed,
        episode=episode,
        max_steps=spec.max_steps,
        home_env=home_env,
    ).to_dict()


def input_hashes(spec: EvalSpec) -> dict:
    """The sha256 of the files an evaluation runs (policy, predictor, map), recorded in every
    episode row so that a number can be traced to the weights behind it."""
    from ..robomimic import file_sha256

    return {
        f"{name}_sha256": file_sha256(path)
        for name, path in (("policy", spec.policy), ("predictor", spec.predictor), ("reach", spec.reach))
        if path
    }


def _done_episodes(output: Path, spec: EvalSpec, hashes: dict) -> dict[int, dict]:
    done = {}
    if not output.exists():
        return done
    for n, line in enumerate(output.read_text().splitlines(), 1):
        if not line.strip():
            continue
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            raise KeyposeError(f"{output}: line {n} is not JSON; remove it or choose another output") from None
        # Logs written before the sampler was recorded used DDIM with 10 steps.
        if (
            row.get("task"),
            row.get("robot"),
            row.get("method"),
            row.get("seed"),
            row.get("sampler", "ddim"),
            row.get("denoise_steps", 10),
        ) != (spec.task, spec.robot, spec.method, spec.seed, spec.sampler, spec.steps):
            raise KeyposeError(
                f"{output}: line {n} belongs to another evaluation ({row.get('task')}, "
                f"{row.get('robot')}, {row.get('method')}, seed {row.get('seed')}, "
                f"{row.get('sampler', 'ddim')} {row.get('denoise_steps', 10)} steps)"
            )
        changed = [k for k, v in hashes.items() if k in row and row[k] != v]
        if changed:
            raise KeyposeError(
                f"{output}: line {n} was evaluated with other files ({', '.join(changed)} differ); "
                f"choose another output for these weights"
            )
        done[int(row["episode"])] = row
    return done


def summarise(rows: list[dict]) -> dict:
    """Success rate, steps, filter acceptance and fallback, and the time shares of the stages."""
    if not rows:
        return {"episodes": 0}
    times = {k: float(sum(r["seconds"][k] for r in rows)) for k in rows[0]["seconds"]}
    planning = times["predictor"] + times["filter"] + times["policy"]
    acc = [r["acceptance"] for r in rows if r["acceptance"] is not None]
    fb = [r["fallback_rate"] for r in rows if r["fallback_rate"] is not None]
    return {
        "episodes": len(rows),
        "success_rate": float(np.mean([r["success"] for r in rows])),
        "mean_steps": float(np.mean([r["steps"] for r in rows])),
        "acceptance": float(np.mean(acc)) if acc else None,
        "fallback_rate": float(np.mean(fb)) if fb else None,
        "seconds": times,
        "planning_share_of_simulation": planning / times["simulation"] if times["simulation"] else None,
    }


def evaluate(
    spec: EvalSpec,
    episodes: int,
    output: str | Path,
    *,
    workers: int = 1,
    backend: str = "local",
    address: str | None = None,
    progress: bool = True,
) -> dict:
    """Runs the episodes `0 .. episodes - 1` not yet in `output` and returns the summary of all."""
    spec.check()
    if backend not in BACKENDS:
        raise KeyposeError(f"--backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
    if episodes < 1 or workers < 1:
        raise KeyposeError("--episodes and --workers must be positive")
    output = Path(output)
    if output.exists() and not output.is_file():
        raise KeyposeError(f"{output} exists and is not a regular file")
    output.parent.mkdir(parents=True, exist_ok=True)
    hashes = input_hashes(spec)
    done = _done_episodes(output, spec, hashes)
    todo = [e for e in range(episodes) if e not in done]
    bar = progress_bar(
        episodes,
        initial=episodes - len(todo),
        enabled=progress,
        unit="episode",
        desc=f"{spec.task} {spec.robot} {spec.method}",
    )

    def record(row: dict) -> None:
        row = {**row, "sampler": spec.sampler, "denoise_steps": spec.steps, **hashes}
        done[row["episode"]] = row
        with open(output, "a") as f:  # one line per finished episode: the cache
            f.write(json.dumps(row) + "\n")
        bar.update(1)
        bar.set_postfix(success=f"{np.mean([r['success'] for r in done.values()]):.2f}")

    if todo and backend == "ray":
        _run_ray(spec, todo, record, workers, address)
    elif todo and workers == 1:
        for e in todo:
            record(run_one(spec, e))
    elif todo:
        import multiprocessing

        with ProcessPoolExecutor(
            max_workers=min(workers, len(todo)), mp_context=multiprocessing.get_context("spawn")
        ) as pool:
            futures = [pool.submit(run_one, spec, e) for e in todo]
            for future in as_completed(futures):
                record(future.result())
    bar.close()
    rows = [done[e] for e in sorted(done) if e < episodes]
    return {"spec": asdict(spec), **summarise(rows)}


def _run_ray(spec: EvalSpec, todo: list[int], record, workers: int, address: str | None) -> None:
    try:
        import ray
    except ImportError:
        raise KeyposeError("--backend ray needs Ray: pip install 'keypose[ray]'") from None
    started = False
    if not ray.is_initialized():
        ray.init(
            address=address,
            num_cpus=None if address else workers,
            include_dashboard=False,
            log_to_driver=False,
            runtime_env={"env_vars": {"OMP_NUM_THREADS": "1"}},
        )
        started = True
    try:
        task = ray.remote(num_cpus=1)(run_one)
        pending = [task.remote(spec, e) for e in todo]
        while pending:
            finished, pending = ray.wait(pending, num_returns=1)
            record(ray.get(finished[0]))
    finally:
        if started:
            ray.shutdown()
