"""Ground-truth event frames of a demonstration, from gripper commands and simulator contacts.

Frames are 0-indexed steps of the demo: frame ``t`` is the state ``states[t]`` (and ``obs[t]``) in
which action ``actions[t]`` is issued. Per frame the recorder notes the gripper command and four
contact facts of that state (see :meth:`keypose.sim.scene.Scene.contacts`): the object touches
both fingers (``held``), its support (the left bin for Can, the table for Square), its goal (the
right bin for Can, the table for Square) and the square peg (``peg``: touching it, or the peg's top
already inside the nut's hole, since a well-aligned nut can slide on without touching).

Events (each an int array, one entry per effective grasp, so a retry does not add entries):

- ``grasp``: first frame of a closed-command run during which the object is held (at least
  :data:`MIN_HELD_FRAMES` frames). Closed runs that never hold the object are missed grasps
  (``missed_grasp``).
- ``release``: first open-command frame after a holding run.
- ``detach``: first frame of the holding run from which the object stays off its support for at
  least :data:`MIN_OFF_FRAMES` frames (or to the end of the run).
- ``interact``: first frame of the holding run in which the nut touches the peg or the peg's top
  enters its hole, whichever comes first (Square).
- ``land``: first frame at or after the release in which the object touches its goal surface
  (the right bin for Can, the table under the peg for Square).
"""

from __future__ import annotations

import numpy as np

from ..workflow import PRIMITIVES

#: The ground-truth events: one per primitive of the core (keypose.workflow.PRIMITIVES).
EVENT_TYPES = PRIMITIVES
#: A closed run must keep the object between both fingers this long to count as a grasp.
MIN_HELD_FRAMES = 3
#: Detach needs the object off its support for this many consecutive frames.
MIN_OFF_FRAMES = 5


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """Half-open ``[start, end)`` runs of True in a boolean array."""
    mask = np.asarray(mask, dtype=bool)
    edges = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    starts = np.flatnonzero(edges == 1)
    ends = np.flatnonzero(edges == -1)
    return list(zip(starts.tolist(), ends.tolist()))


def ground_truth(
    task: str, grip: np.ndarray, held: np.ndarray, support: np.ndarray, goal: np.ndarray, peg: np.ndarray
) -> dict[str, np.ndarray]:
    """Event frames from per-frame arrays of length T (see the module docstring).

    ``grip`` is the gripper command (-1 open, +1 closed); the others are booleans per frame.
    Returns int64 arrays keyed by event type plus ``missed_grasp``.
    """
    grip = np.asarray(grip, dtype=np.float64)
    held, support, goal, peg = (np.asarray(a, dtype=bool) for a in (held, support, goal, peg))
    n = len(grip)
    events = {name: [] for name in EVENT_TYPES + ("missed_grasp",)}
    for start, end in _runs(grip > 0):
        if held[start:end].sum() < MIN_HELD_FRAMES:
            events["missed_grasp"].append(start)
            continue
        events["grasp"].append(start)
        if end < n:
            events["release"].append(end)
        off = ~support[start:end]
        for t in range(end - start):
            window = off[t : t + MIN_OFF_FRAMES]
            if window.all() and held[start + t]:
                events["detach"].append(start + t)
                break
        if task == "square":
            touching = np.flatnonzero(peg[start:end])
            if touching.size:
                events["interact"].append(start + int(touching[0]))
        if end < n:
            landed = np.flatnonzero(goal[end:])
            if landed.size:
                events["land"].append(end + int(landed[0]))
    return {name: np.asarray(frames, dtype=np.int64) for name, frames in events.items()}
