"""Generate N successful scripted demonstrations in parallel, reproducibly by seed.

Attempt ``k`` of a run with seed ``s`` is fully determined by ``(s, k)`` (the environment's
placement and the expert's choices both derive from it), so the dataset is the first N successful
attempts in attempt order whatever the number of worker processes.
"""

from __future__ import annotations

import collections
import multiprocessing
import os
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path

from .._version import __version__
from ..errors import KeyposeError
from ..progress import progress as progress_bar
from .env import task_spec
from .episode import Episode, Recorder
from .expert import ExpertConfig
from .writer import DatasetWriter


@dataclass
class GenerateReport:
    """What a run produced: the file, the counts, the expert's success rate, the time."""

    path: Path
    task: str
    demos: int
    attempts: int
    seconds: float
    workers: int
    failures: dict = field(default_factory=dict)
    insertion_modes: dict = field(default_factory=dict)
    retries: int = 0
    frames: int = 0

    @property
    def success_rate(self) -> float:
        return self.demos / self.attempts if self.attempts else 0.0

    def summary(self) -> str:
        lines = [
            f"wrote {self.demos} {self.task} demos ({self.frames} frames) to {self.path}",
            f"expert success rate {self.success_rate:.3f} ({self.demos}/{self.attempts} "
            f"attempts) in {self.seconds:.0f} s with {self.workers} worker(s)",
        ]
        if self.failures:
            lines.append("failed attempts: " + "; ".join(f"{n}x {why}" for why, n in sorted(self.failures.items())))
        if self.insertion_modes:
            lines.append("insertion modes: " + ", ".join(f"{k}: {v}" for k, v in sorted(self.insertion_modes.items())))
        if self.retries:
            lines.append(f"demos with a missed grasp and a re-grasp: {self.retries}")
        return "\n".join(lines)


# -- worker side ----------------------------------------------------------------------------
_RECORDER: Recorder | None = None


def _init_worker(task: str, robot: str, gripper: str | None, config: dict) -> None:
    global _RECORDER
    _RECORDER = Recorder(task, robot=robot, gripper=gripper, config=ExpertConfig(**config))


def _work(seed: int, attempt: int) -> Episode:
    return _RECORDER.record(seed, attempt)


def _env_args(task: str, robot: str, gripper: str | None) -> dict:
    from .env import make_env

    env = make_env(task, robot=robot, gripper=gripper)
    try:
        return env.keypose_env_args
    finally:
        env.close()


# -- driver ---------------------------------------------------------------------------------
def generate(
    task: str,
    n: int,
    seed: int,
    out: str | Path,
    workers: int = 1,
    robot: str = "Panda",
    gripper: str | None = "PandaGripper",
    config: ExpertConfig | None = None,
    valid_fraction: float = 0.1,
    max_attempts: int | None = None,
    progress: bool = True,
) -> GenerateReport:
    """Write ``n`` successful demos of ``task`` to ``out`` (robomimic HDF5; docs/demos.md)."""
    spec = task_spec(task)
    if n < 1:
        raise KeyposeError(f"number of demos must be at least 1, got {n}")
    workers = max(1, int(workers))
    config = config or ExpertConfig()
    max_attempts = max_attempts or 3 * n + 20
    out = Path(out)
    started = time.perf_counter()
    failures: collections.Counter = collections.Counter()
    modes: collections.Counter = collections.Counter()
    retries = 0
    bar = progress_bar(n, desc=f"{spec.name} demos", unit="demo", enabled=progress)
    pending: dict[int, Episode] = {}
    next_attempt = 0  # next attempt to hand out
    next_written = 0  # next attempt to consume, in order

    def consume(writer: DatasetWriter) -> None:
        nonlocal next_written, retries
        while next_written in pending and len(writer.names) < n:
            episode = pending.pop(next_written)
            next_written += 1
            if episode.success:
                writer.add(episode)
                retries += bool(episode.info.get("retry"))
                if "insertion_mode" in episode.info:
                    modes[int(episode.info["insertion_mode"])] += 1
                bar.update(1)
            else:
                failures[episode.reason] += 1
            bar.set_postfix(attempts=next_written, rate=f"{len(writer.names) / next_written:.2f}")
        if len(writer.names) < n and next_written >= max_attempts:
            raise KeyposeError(
                f"{spec.name}: only {len(writer.names)} of {n} demos succeeded in "
                f"{max_attempts} attempts; failures: {dict(failures)}"
            )

    info = {
        "task": spec.name,
        "robot": robot,
        "gripper": gripper or "default",
        "seed": int(seed),
        "expert": config.to_dict(),
        "keypose_version": __version__,
        "valid_fraction": valid_fraction,
    }
    try:
        if workers == 1:
            recorder = Recorder(spec.name, robot=robot, gripper=gripper, config=config)
            try:
                with DatasetWriter(out, recorder.env_args, info) as writer:
                    while len(writer.names) < n:
                        pending[next_attempt] = recorder.record(seed, next_attempt)
                        next_attempt += 1
                        consume(writer)
                    _finish(writer, seed, valid_fraction, next_written, failures, modes)
            finally:
                recorder.close()
        else:
            env_args = _env_args(spec.name, robot, gripper)
            context = multiprocessing.get_context("spawn")
            with ProcessPoolExecutor(
                workers,
                mp_context=context,
                initializer=_init_worker,
                initargs=(spec.name, robot, gripper, config.to_dict()),
            ) as pool:
                in_flight = {}
                try:
                    with DatasetWriter(out, env_args, info) as writer:
                        while len(writer.names) < n:
                            # Keep every worker busy, but do not run far ahead of the writer.
                            while (
                                len(in_flight) < 2 * workers
                                and next_attempt < max_attempts
                                and next_attempt < next_written + 4 * workers + (n - len(writer.names))
                            ):
                                future = pool.submit(_work, seed, next_attempt)
                                in_flight[future] = next_attempt
                                next_attempt += 1
                            done, _ = wait(in_flight, return_when=FIRST_COMPLETED)
                            for future in done:
                                pending[in_flight.pop(future)] = future.result()
                            consume(writer)
                        _finish(writer, seed, valid_fraction, next_written, failures, modes)
                finally:
                    for future in in_flight:
                        future.cancel()
    finally:
        bar.close()
    return GenerateReport(
        path=out,
        task=spec.name,
        demos=n,
        attempts=next_written,
        seconds=time.perf_counter() - started,
        workers=workers,
        failures=dict(failures),
        insertion_modes=dict(modes),
        retries=retries,
        frames=writer.total,
    )


def _finish(writer: DatasetWriter, seed: int, valid_fraction: float, attempts: int, failures, modes) -> None:
    writer.close(
        valid_fraction=valid_fraction,
        split_seed=seed,
        info={
            "attempts": attempts,
            "success_rate": len(writer.names) / attempts,
            "failures": dict(failures),
            "insertion_modes": {str(k): v for k, v in sorted(modes.items())},
        },
    )


def default_workers() -> int:
    return max(1, min(os.cpu_count() or 1, 8))
