"""Frames of one evaluation episode, side by side (the paper's Fig. 3; docs/transfer.md).

The episode is the one `keypose eval` runs at the same index (same initial state, same planner
noise), rendered offscreen while it runs: a few frames evenly spaced over the episode and its
last frame, each titled with its control step, in one PNG.
"""

from __future__ import annotations

from pathlib import Path

from .evaluate import EvalSpec, make_planner


def filmstrip(
    spec: EvalSpec, output, *, episode: int = 0, frames: int = 6, camera: str = "agentview", size: int = 224
) -> dict:
    """Runs episode `episode` of `spec` with an offscreen camera and writes `frames` of it (the
    last one included) to `output` (PNG); returns the episode's log line."""
    from ..plotting import _pyplot, save_figure
    from ..sim import env as simenv
    from ..sim.render import configure_gl
    from .rollout import demo_robot_env, run_episode

    if frames < 2:
        raise ValueError(f"frames must be at least 2, got {frames}")
    configure_gl()
    env = simenv.make_env(spec.task, spec.robot, spec.gripper, render=True, camera=camera, size=size)
    shots: dict[int, object] = {}
    every = max(1, spec.max_steps // (frames - 1))

    def render():
        return env.sim.render(camera_name=camera, width=size, height=size)[::-1]

    def grab(env, step):
        if step % every == 0:
            shots[step] = render()

    try:
        result = run_episode(
            env,
            make_planner(spec),
            task=spec.task,
            robot=spec.robot,
            seed=spec.seed,
            episode=episode,
            max_steps=spec.max_steps,
            on_step=grab,
            home_env=demo_robot_env(spec.task, spec.robot, spec.gripper),
        ).to_dict()
        last = result["steps"]
        last_image = shots[last] if last in shots else render()  # the scene as the episode ended
    finally:
        env.close()
    images = [(t, shots[t]) for t in sorted(shots) if t != last][: frames - 1] + [(last, last_image)]
    plt = _pyplot()
    fig, axes = plt.subplots(1, len(images), figsize=(1.9 * len(images), 2.3))
    for ax, (step, image) in zip(axes, images):
        ax.imshow(image)
        ax.set_title(f"step {step}", fontsize=8)
        ax.axis("off")
    fig.suptitle(f"{spec.task} {spec.robot} {spec.method.upper()}, episode {episode}: {result['outcome']}", fontsize=9)
    fig.tight_layout()
    save_figure(fig, Path(output), dpi=100)
    plt.close(fig)
    return result
