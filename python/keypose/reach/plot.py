"""Pictures of a map: coverage and score slices (docs/reach.md)."""

from __future__ import annotations

import os

import numpy as np

from .map import ReachMap, topdown_bins
from .mjcf import ReachError

# --------------------------------------------------------------------------------------------
# Plotting


def plot(reach_map: ReachMap, *, z: float | None = None, kind: str = "coverage", output=None, ax=None):
    """Draws one horizontal slice of the map over the table: per voxel, the share of
    orientation bins that are reachable (``kind="coverage"``) or of the top-down bins
    (``"topdown"``, site z axis within 30 degrees of down). ``z`` (m) picks the layer (default:
    the second above the table). Saves to ``output`` when given; returns the figure."""
    import matplotlib

    if ax is None and output is not None:
        matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    if kind == "coverage":
        coverage = reach_map.voxel_coverage()
        label = "share of orientation bins reachable"
    elif kind == "topdown":
        coverage = reach_map.voxel_coverage(topdown_bins(reach_map.orientation_n))
        label = "share of top-down bins (tilt <= 30 deg) reachable"
    else:
        raise ReachError(f"kind must be 'coverage' or 'topdown', got {kind!r}")
    lo, hi = reach_map.bounds
    res = reach_map.resolution
    if z is None:
        layer = min(1, reach_map.dims[2] - 1)
    else:
        layer = int(np.floor((float(z) - lo[2]) / res))
        if not 0 <= layer < reach_map.dims[2]:
            raise ReachError(f"z = {z} m is outside the map ({lo[2]:.3f} to {hi[2]:.3f} m)")
    z_lo = lo[2] + layer * res
    if ax is None:
        fig, ax = plt.subplots(figsize=(6.4, 5.2))
    else:
        fig = ax.figure
    image = ax.imshow(
        coverage[:, :, layer].T,
        origin="lower",
        extent=(lo[0], hi[0], lo[1], hi[1]),
        vmin=0,
        vmax=1,
        cmap="viridis",
        interpolation="nearest",
    )
    fig.colorbar(image, ax=ax, label=label)
    ax.add_patch(
        plt.Rectangle(
            (lo[0], lo[1]), hi[0] - lo[0], hi[1] - lo[1], fill=False, edgecolor="white", linewidth=1.5, linestyle="--"
        )
    )
    base = reach_map.base_pose
    ax.plot([base[0]], [base[1]], marker="^", color="red", markersize=10, linestyle="none", label="robot base")
    ax.set_xlim(min(lo[0], base[0]) - 0.05, hi[0] + 0.05)
    ax.set_ylim(lo[1] - 0.05, hi[1] + 0.05)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(f"{reach_map.robot} / {reach_map.task}: z = {z_lo:.2f} to {z_lo + res:.2f} m")
    ax.legend(loc="upper right", fontsize="small")
    if output is not None:
        import io

        from ..outputs import write_bytes

        buffer = io.BytesIO()
        fig.savefig(buffer, format=os.path.splitext(os.fspath(output))[1][1:] or "png", dpi=120, bbox_inches="tight")
        write_bytes(output, buffer.getvalue())
    return fig
