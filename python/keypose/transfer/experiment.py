"""`keypose experiment transfer`: the paper's Table II at this machine's scale, every stage
cached (docs/transfer.md, "The experiment").

Stages, each skipped when its output exists (training resumes from its checkpoint, evaluation
from its episode log), so that an interrupted run continues where it stopped:

1. scripted Panda demos of each task and their labels;
2. the keypose predictor of each task;
3. DP and KP policies of each task and training seed, with the weights of the kept epochs;
4. a reachability map of each arm for each task;
5. the evaluation grid: task x robot x method x (seed, kept epoch) x episodes;
6. the report: per cell the mean and standard deviation of the success rate over the policy
   checkpoints, the filter's acceptance and fallback per arm.

Every stage runs the `keypose` command it stands for, in this process, so the experiment uses
exactly the code paths a user does.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

from ..errors import KeyposeError
from .rollout import METHODS

TASKS = ("can", "square")
ROBOTS = ("Panda", "Kinova3", "UR5e")


@dataclass
class ExperimentPreset:
    demos: int
    policy_preset: str
    predictor_preset: str
    seeds: list[int]
    epochs: int
    keep_epochs: list[int]
    episodes: int
    workers: int = 2
    # The policies' sampler in the rollouts: diffusion_policy evaluates with DDPM, 100 steps.
    sampler: str = "ddpm"
    denoise_steps: int = 100
    map_samples: int | None = None  # FK samples of each map; None: keypose reach build's default


PRESETS = {
    "cpu": ExperimentPreset(
        demos=200,
        policy_preset="cpu",
        predictor_preset="default",
        seeds=[0],
        epochs=70,
        keep_epochs=[60, 65, 70],
        episodes=20,
    ),
    # Every stage from nothing in minutes: checks an installation end to end, measures nothing.
    "smoke": ExperimentPreset(
        demos=4,
        policy_preset="cpu",
        predictor_preset="small",
        seeds=[0],
        epochs=1,
        keep_epochs=[1],
        episodes=1,
        sampler="ddim",
        denoise_steps=10,
        map_samples=100_000,
    ),
    "paper": ExperimentPreset(
        demos=200,
        policy_preset="paper",
        predictor_preset="default",
        seeds=[0, 1, 2],
        epochs=3000,
        keep_epochs=[2000, 2500, 3000],
        episodes=50,
        map_samples=20_000_000,
    ),
}


@dataclass
class Experiment:
    root: Path
    preset: ExperimentPreset
    tasks: tuple = TASKS
    robots: tuple = ROBOTS
    methods: tuple = METHODS
    deadline: float | None = None
    log: list = field(default_factory=list)

    # Paths: one place that names every artefact.
    def data(self, task):
        return self.root / "data" / f"{task}.hdf5"

    def labels(self, task):
        return self.root / "data" / f"{task}_labels.hdf5"

    def predictor(self, task):
        return self.root / "predictor" / f"{task}.ckpt"

    def policy(self, task, kind, seed):
        return self.root / "policy" / f"{task}_{kind}_s{seed}.ckpt"

    def kept(self, task, kind, seed, epoch):
        from ..policy.training import kept_weight_path

        return kept_weight_path(self.policy(task, kind, seed), epoch)

    def reach_map(self, robot, task):
        return self.root / "reach" / f"{robot}_{task}.kpreach"

    def episodes_log(self, task, robot, method, seed, epoch):
        return self.root / "eval" / f"{task}_{robot}_{method.replace('+', '-')}_s{seed}_e{epoch:04d}.jsonl"

    # ----------------------------------------------------------------------------------
    def _cli(self, argv: list[str]) -> None:
        from .. import cli

        # The experiment owns its output tree; the commands refuse a missing output folder.
        if "-o" in argv:
            Path(argv[argv.index("-o") + 1]).parent.mkdir(parents=True, exist_ok=True)
        self.log.append(" ".join(["keypose"] + argv))
        print("$ keypose " + " ".join(argv), file=sys.stderr, flush=True)
        if cli.main(argv) != 0:
            raise KeyposeError(f"stage failed: keypose {' '.join(argv)}")

    def _minutes_left(self) -> float | None:
        return None if self.deadline is None else (self.deadline - time.time()) / 60.0

    def _out_of_time(self) -> bool:
        left = self._minutes_left()
        return left is not None and left <= 0

    def run(self) -> bool:
        """Runs the stages not yet done; returns True when everything is done."""
        p = self.preset
        for task in self.tasks:
            if self._out_of_time():
                return False
            if not self.data(task).exists():
                self._cli(
                    [
                        "demos",
                        "--task",
                        task,
                        "-n",
                        str(p.demos),
                        "--seed",
                        "0",
                        "-o",
                        str(self.data(task)),
                        "--workers",
                        str(p.workers),
                        "--quiet",
                    ]
                )
            if not self.labels(task).exists():
                self._cli(["label", str(self.data(task)), "--task", task, "-o", str(self.labels(task))])
            if not self.predictor(task).with_suffix(".kpw").exists():  # written when training ends
                resume = ["--resume", str(self.predictor(task))] if self.predictor(task).exists() else []
                self._cli(
                    [
                        "train",
                        "predictor",
                        str(self.labels(task)),
                        "--preset",
                        p.predictor_preset,
                        "-o",
                        str(self.predictor(task)),
                        "--quiet",
                        *resume,
                    ]
                )
        for task in self.tasks:
            for kind in ("dp", "kp"):
                for seed in p.seeds:
                    if self._out_of_time():
                        return False
                    if not self._policy_done(task, kind, seed):
                        self._train(task, kind, seed)
                    if not self._policy_done(task, kind, seed):
                        return False
        for task in self.tasks:
            for robot in self.robots:
                if self._out_of_time():
                    return False
                if any(m.startswith("kp+reach") for m in self.methods) and not self.reach_map(robot, task).exists():
                    samples = [] if p.map_samples is None else ["--samples", str(p.map_samples)]
                    self._cli(
                        [
                            "reach",
                            "build",
                            "--robot",
                            robot,
                            "--task",
                            task,
                            *samples,
                            "-o",
                            str(self.reach_map(robot, task)),
                        ]
                    )
        for task, robot, method, seed, epoch in self.cells():
            if self._out_of_time():
                return False
            self._eval(task, robot, method, seed, epoch)
        return True

    def _policy_done(self, task, kind, seed) -> bool:
        return all(self.kept(task, kind, seed, e).exists() for e in self.preset.keep_epochs)

    def _train(self, task, kind, seed) -> None:
        p = self.preset
        ckpt = self.policy(task, kind, seed)
        argv = [
            "train",
            "policy",
            str(self.labels(task)),
            "--kind",
            kind,
            "--preset",
            p.policy_preset,
            "--epochs",
            str(p.epochs),
            "--seed",
            str(seed),
            "-o",
            str(ckpt),
            "--quiet",
            "--keep-epochs",
            ",".join(str(e) for e in p.keep_epochs),
        ]
        if ckpt.exists():
            argv += ["--resume", str(ckpt)]
        left = self._minutes_left()
        if left is not None:
            argv += ["--max-minutes", f"{max(left, 0.1):.2f}"]
        self._cli(argv)

    def cells(self):
        """The evaluation grid, the last kept epoch first: a run stopped part-way has a whole
        table at one checkpoint before it starts on the next."""
        for epoch in sorted(self.preset.keep_epochs, reverse=True):
            for seed in self.preset.seeds:
                for task in self.tasks:
                    for robot in self.robots:
                        for method in self.methods:
                            yield task, robot, method, seed, epoch

    def _eval(self, task, robot, method, seed, epoch) -> None:
        kind = "dp" if method == "dp" else "kp"
        argv = [
            "eval",
            "--task",
            task,
            "--robot",
            robot,
            "--method",
            method,
            "--policy",
            str(self.kept(task, kind, seed, epoch)),
            "--episodes",
            str(self.preset.episodes),
            "--workers",
            str(self.preset.workers),
            "--sampler",
            self.preset.sampler,
            "--denoise-steps",
            str(self.preset.denoise_steps),
            "-o",
            str(self.episodes_log(task, robot, method, seed, epoch)),
            "--quiet",
        ]
        if method != "dp":
            argv += ["--predictor", str(self.predictor(task).with_suffix(".kpw"))]
        if method.startswith("kp+reach"):
            argv += ["--reach", str(self.reach_map(robot, task))]
        self._cli(argv)

    # ----------------------------------------------------------------------------------
    def logs(self) -> list[Path]:
        """The episode logs present: those of the grid and any other checkpoint evaluated
        into the same folder (e.g. after training was extended)."""
        return sorted((self.root / "eval").glob("*.jsonl"))

    def table(self) -> dict:
        """:func:`keypose.transfer.report.summarise` of every episode log present."""
        from .report import read_logs, summarise

        return summarise(read_logs(self.logs()))


def choose_preset(preset: str, *, workers: int | None = None, seeds=None) -> ExperimentPreset:
    """A preset by name, with the worker count and the training seeds optionally replaced."""
    if preset not in PRESETS:
        raise KeyposeError(f"--preset must be one of {', '.join(PRESETS)}, got {preset!r}")
    chosen = PRESETS[preset]
    if workers is not None:
        chosen = replace(chosen, workers=int(workers))
    if seeds is not None:
        seeds = [int(s) for s in seeds]
        if not seeds or any(s < 0 for s in seeds) or len(set(seeds)) != len(seeds):
            raise KeyposeError(f"--seeds must be distinct non-negative integers, got {seeds}")
        chosen = replace(chosen, seeds=seeds)
    return chosen


def run_experiment(
    root: str | Path,
    preset: str = "cpu",
    *,
    tasks=TASKS,
    robots=ROBOTS,
    methods=METHODS,
    max_minutes: float = 0.0,
    workers: int | None = None,
    seeds=None,
) -> Experiment:
    chosen = choose_preset(preset, workers=workers, seeds=seeds)
    exp = Experiment(
        Path(root),
        chosen,
        tuple(tasks),
        tuple(robots),
        tuple(methods),
        deadline=time.time() + 60.0 * max_minutes if max_minutes > 0 else None,
    )
    exp.root.mkdir(parents=True, exist_ok=True)
    exp.run()
    return exp
