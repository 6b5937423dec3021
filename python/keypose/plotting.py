"""Figures of a labelled demo: the paper's Fig. 1 timeline and the 3-D end-effector path.

:func:`plot_demo` draws both side by side for one :class:`~keypose.DemoLabels`:

- per axis (x, y, z): the averaged velocity the labeller thresholds, the thresholds, the axis
  labels as shading (moving + / -), and the smoothed position on a second scale;
- the merged segment boundaries as thin vertical lines through every row;
- the motion timeline: moving phases, stable phases and their slow-moving runs, and under it the
  gripper: closing and opening intervals (the sentinel hatched) over the finger opening;
- the events: where the workflow put each one (the VLM's frame, scaled: hollow) and where the
  correspondence rules moved it (filled), joined by an arrow; unmatched events in grey;
- the 3-D path, coloured by time, with the keyposes numbered in event order.

Matplotlib runs with the Agg backend (no display needed). :func:`save_figure` writes atomically.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .errors import KeyposeError
from .outputs import atomic_output
from .workflow import PRIMITIVES

#: Colour of each primitive's events and keyposes, in the core's order of the primitives.
PRIMITIVE_COLOURS = dict(zip(PRIMITIVES, ("#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#17becf")))
_AXES = ("x", "y", "z")
_MOVE_COLOURS = {1: "#fbb4ae", -1: "#b3cde3"}


def _pyplot():
    import matplotlib

    if matplotlib.get_backend().lower() not in ("agg", "module://matplotlib_inline.backend_inline"):
        matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _runs(values: np.ndarray):
    """(start, end, value) of maximal runs of equal values."""
    values = np.asarray(values)
    if values.size == 0:
        return []
    edges = np.flatnonzero(np.diff(values)) + 1
    starts = np.concatenate([[0], edges])
    ends = np.concatenate([edges, [values.size]])
    return [(int(s), int(e), values[s]) for s, e in zip(starts, ends)]


def plot_demo(demo, config=None, title: str | None = None, path_3d: bool = True):
    """The timeline figure (and the 3-D path) of one labelled demo; returns the Figure.

    ``demo`` is a :class:`~keypose.DemoLabels` that was labelled (has arrays); ``config`` the
    :class:`~keypose.LabelConfig` used, for the velocity thresholds (omitted: no threshold lines).
    """
    if not len(demo.arrays):
        raise KeyposeError(
            f"{demo.name}: nothing to plot: the demo was not labelled ({'; '.join(demo.problems) or 'no arrays'})"
        )
    plt = _pyplot()
    n = demo.num_frames
    fig = plt.figure(figsize=(15.5 if path_3d else 11.5, 9.0), dpi=110)
    grid = fig.add_gridspec(
        5,
        2 if path_3d else 1,
        width_ratios=[2.3, 1.0] if path_3d else None,
        height_ratios=[1, 1, 1, 0.9, 0.8],
        hspace=0.12,
        wspace=0.16,
        left=0.06,
        right=0.97,
        top=0.93,
        bottom=0.1,
    )
    rows = [fig.add_subplot(grid[0, 0])]
    rows += [fig.add_subplot(grid[i, 0], sharex=rows[0]) for i in range(1, 5)]
    frames = np.arange(n)
    averaged = demo["averaged_velocity"]
    smoothed = demo["smoothed"]
    labels = demo["axis_labels"]
    theta = tuple(config.theta) if config is not None else None
    for axis, ax in enumerate(rows[:3]):
        for start, end, value in _runs(labels[:, axis]):
            if value:
                ax.axvspan(start, end, color=_MOVE_COLOURS[int(value)], alpha=0.6, lw=0)
        ax.plot(frames, averaged[:, axis], color="#1f3b73", lw=1.3, label="averaged velocity")
        if theta is not None:
            for sign in (1, -1):
                ax.axhline(sign * theta[axis], color="#555555", lw=0.8, ls="--")
        ax.axhline(0, color="#999999", lw=0.5)
        ax.set_ylabel(f"v{_AXES[axis]}")
        twin = ax.twinx()
        twin.plot(frames, smoothed[:, axis], color="#8c6d31", lw=1.0, alpha=0.9)
        twin.set_ylabel(f"{_AXES[axis]} (m)", color="#8c6d31", fontsize=8)
        twin.tick_params(axis="y", labelsize=7, colors="#8c6d31")
    rows[0].set_title(
        "per-axis velocity (blue line; dashed: thresholds; shading: +/- labels) and smoothed position (brown)",
        fontsize=9,
        loc="left",
    )

    # Motion timeline and gripper.
    ax = rows[3]
    for (start, end), signature in zip(demo["phases"], demo["phase_signatures"]):
        moving = bool(np.any(signature))
        ax.broken_barh(
            [(start, end - start)], (1.15, 0.7), facecolor="#6a51a3" if moving else "#d9d9d9", edgecolor="white"
        )
        if moving and end - start > n / 40:
            text = "".join(f"{a}{'+' if s > 0 else '-'}" for a, s in zip(_AXES, signature) if s)
            ax.text((start + end) / 2, 1.5, text, ha="center", va="center", fontsize=7, color="white")
    for (start, end), signature in zip(demo["timeline"], demo["timeline_signatures"]):
        if np.any(np.abs(signature) == 2):
            ax.broken_barh(
                [(start, end - start)], (1.15, 0.7), facecolor="none", edgecolor="#6a51a3", hatch="///", lw=0.5
            )
    width = demo["gripper_width"]
    top = max(float(width.max()), 1e-6)
    ax.plot(frames, 0.1 + 0.85 * width / top, color="#444444", lw=1.0)
    for (start, end), kind, sentinel in zip(demo["gripper_intervals"], demo["gripper_kinds"], demo["gripper_sentinel"]):
        colour = "#e6550d" if kind == 1 else "#31a354"
        ax.broken_barh(
            [(start, max(end - start, 1))],
            (0.05, 0.9),
            facecolor=colour,
            alpha=0.45,
            hatch="xx" if sentinel else None,
            edgecolor=colour,
        )
    ax.set_ylim(0, 2.0)
    ax.set_yticks([0.5, 1.5], ["gripper", "phases"])
    ax.tick_params(axis="y", length=0)
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    handles = [
        Patch(color="#6a51a3", label="moving phase"),
        Patch(color="#d9d9d9", label="stable phase"),
        Patch(facecolor="none", edgecolor="#6a51a3", hatch="///", label="slow-moving run"),
        Patch(color="#e6550d", alpha=0.45, label="gripper closing"),
        Patch(color="#31a354", alpha=0.45, label="gripper opening"),
        Line2D([], [], color="#444444", lw=1.0, label="finger opening"),
        Line2D([], [], color="#999999", lw=0.8, ls=":", label="segment boundary"),
    ]
    # The onset speed is made by the project's rules (not in reference mode).
    with_onset = len(demo.arrays.get("onset_speed", ())) == len(frames)
    if with_onset:
        handles.append(Line2D([], [], color="#9e9ac8", lw=0.9, label="onset speed"))
    handles += [Line2D([], [], color=c, marker="o", lw=0, label=p) for p, c in PRIMITIVE_COLOURS.items()]
    fig.legend(
        handles=handles,
        loc="lower center",
        ncol=len(handles),
        fontsize=7.5,
        frameon=False,
        bbox_to_anchor=(0.5, 0.0),
        handlelength=1.6,
        columnspacing=1.2,
    )

    # Events: the workflow's frame (hollow) and the corrected frame (filled).
    ax = rows[4]
    for i, event in enumerate(demo.events):
        colour = PRIMITIVE_COLOURS.get(event.primitive, "black") if event.matched else "#999999"
        y = 0.35 + 0.5 * ((i % 3) / 2)
        ax.plot(event.source_frame, y, marker="v", ms=8, mfc="white", mec=colour, mew=1.5)
        ax.plot(event.frame, y, marker="o", ms=8, color=colour)
        if event.source_frame != event.frame:
            ax.annotate(
                "",
                xy=(event.frame, y),
                xytext=(event.source_frame, y),
                arrowprops=dict(arrowstyle="->", color=colour, lw=1.0),
            )
        ax.text(
            event.frame,
            y + 0.1,
            f"{i}: {event.primitive}" + ("" if event.matched else "?"),
            ha="center",
            va="bottom",
            fontsize=7.5,
            color=colour,
        )
        for row in rows[:4]:
            row.axvline(event.frame, color=colour, lw=1.0, alpha=0.8)
    ax.set_ylim(0, 1.45)
    ax.set_yticks([])
    ax.set_xlabel("frame (20 Hz)")
    if with_onset:
        # The evidence of the detach rule: the lightly smoothed hand speed and its threshold.
        speed_ax = ax.twinx()
        speed_ax.plot(frames, demo["onset_speed"], color="#9e9ac8", lw=0.9, alpha=0.8)
        if config is not None and config.detach_at_onset:
            speed_ax.axhline(config.onset_speed, color="#9e9ac8", lw=0.8, ls="--")
        speed_ax.set_ylabel("onset speed (m/s)", color="#756bb1", fontsize=8)
        speed_ax.tick_params(axis="y", labelsize=7, colors="#756bb1")
        speed_ax.set_ylim(bottom=0)
        ax.set_zorder(speed_ax.get_zorder() + 1)  # the events over the speed line
        ax.patch.set_visible(False)
    ax.text(
        0.003,
        0.97,
        "events: workflow frame (hollow) -> corrected frame (filled); '?': unmatched",
        transform=ax.transAxes,
        fontsize=8.5,
        va="top",
    )
    for boundary in demo["boundaries"][1:-1]:
        for row in rows[:4]:
            row.axvline(boundary, color="#999999", lw=0.5, ls=":")
    rows[0].set_xlim(0, max(n - 1, 1))
    for row in rows[:4]:
        row.tick_params(labelbottom=False)

    if path_3d:
        ax3 = fig.add_subplot(grid[:, 1], projection="3d")
        plot_path_3d(demo, ax3)
    status = "ok" if demo.ok else "flagged: " + "; ".join(demo.problems)
    fig.suptitle(
        title or f"{demo.name}: {n} frames, {len(demo.events)} events ({status})", fontsize=11, x=0.06, ha="left"
    )
    if demo.notes:
        fig.text(0.5, 0.975, "notes: " + "; ".join(demo.notes), fontsize=8, color="#555555", ha="left", va="top")
    return fig


def plot_path_3d(demo, ax=None):
    """The end-effector path coloured by time, with the keyposes numbered; returns the axes."""
    plt = _pyplot()
    if ax is None:
        ax = plt.figure(figsize=(6, 6)).add_subplot(projection="3d")
    positions = demo["smoothed"]
    n = len(positions)
    if n > 1:
        from mpl_toolkits.mplot3d.art3d import Line3DCollection

        colours = plt.get_cmap("viridis")(np.linspace(0, 1, n - 1))
        segments = np.stack([positions[:-1], positions[1:]], axis=1)
        ax.add_collection3d(Line3DCollection(segments, colors=colours, linewidths=1.5))
    # Keypose k is the pose of event keypose_events[k] (every event, except in reference mode).
    for i, pose in zip(demo["keypose_events"], demo.keyposes):
        event = demo.events[i]
        colour = PRIMITIVE_COLOURS.get(event.primitive, "black") if event.matched else "#999999"
        ax.scatter(*pose[:3], color=colour, s=45, depthshade=False, edgecolor="black", lw=0.5)
        ax.text(*pose[:3], f" {i}", fontsize=8, color=colour)
    ax.set_xlabel("x (m)", fontsize=8)
    ax.set_ylabel("y (m)", fontsize=8)
    ax.set_zlabel("z (m)", fontsize=8, labelpad=2)
    ax.tick_params(labelsize=7)
    ax.set_title("end-effector path (dark: start) and keyposes", fontsize=9)
    low, high = positions.min(axis=0), positions.max(axis=0)
    span = float(max(np.max(high - low), 1e-3)) / 2
    for centre, setter in zip((low + high) / 2, (ax.set_xlim, ax.set_ylim, ax.set_zlim)):
        setter(centre - span, centre + span)
    return ax


def save_figure(fig, path: str | Path, dpi: int | None = None) -> Path:
    """Saves a figure atomically (a temporary file renamed into place); the format follows the
    suffix (.png, .pdf, .svg)."""
    path = Path(path)
    formats = fig.canvas.get_supported_filetypes()
    if path.suffix and path.suffix[1:].lower() not in formats:
        raise KeyposeError(
            f"{path}: cannot write a {path.suffix} figure; use one of {', '.join('.' + f for f in sorted(formats))}"
        )
    with atomic_output(path) as temporary:
        # The temporary name ends in .tmp: the format is named, from the destination's suffix.
        fig.savefig(temporary, dpi=dpi, format=(path.suffix[1:].lower() or "png"))
    return path
