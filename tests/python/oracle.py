"""Independent slow reference of docs/labelling.md (numpy/scipy only).

This module re-implements the labelling contract page step by step, for clarity and not for
speed, so that the C++ core (``keypose._core``) can be held to it frame for frame by the parity
tests. It deliberately shares no code with the package (it does not even import it): the only
input it needs is a plain ``config`` dict with the field names of
``keypose.config.LabelConfig``.

Conventions (docs/labelling.md): frames are 0-indexed, intervals half-open ``[start, end)``,
quaternions ``xyzw``, positions in metres, velocities in metres per ``velocity_interval``.

Where the page leaves something open, the reading taken here is marked ``READING:`` at that
spot; the same questions are listed in the report to the page's owner.

Public API
----------
``oracle_label_demo(demo, config, workflow, reference_length=0) -> dict``
``oracle_quat_to_r6d(q)``, ``oracle_r6d_to_quat(r6d)``
``oracle_normalise(keyposes_list) -> (lo, hi)``, ``oracle_apply_norm(x, lo, hi)``

The stage functions (``smooth_positions``, ``averaged_velocity``, ``merge_boundaries``, ...) are
public too, so that tests can check each stage on hand-computed inputs.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.signal import savgol_filter

# Gripper frame labels and interval kinds.
NONE, CLOSING, OPENING = 0, 1, 2

# Event type codes of the result's ``event_types``.
EVENT_CODES = {"grasp": 0, "release": 1, "detach": 2, "interact": 3, "land": 4}
# DESIGN.md section 5: aliases accepted in workflows.
EVENT_ALIASES = {"attach_hang": "interact", "attach_drop": "land"}

KEYPOSE_DIM = 11


# --------------------------------------------------------------------------------------------
# Small helpers.
# --------------------------------------------------------------------------------------------


def runs(values) -> list[tuple[int, int, object]]:
    """Maximal runs of equal values: a list of ``(start, end, value)``, half-open.

    ``values`` is 1-D (scalars) or 2-D (rows compared as tuples).
    """
    values = np.asarray(values)
    out: list[tuple[int, int, object]] = []
    start = 0
    n = len(values)
    for t in range(1, n + 1):
        if t == n or not np.array_equal(values[t], values[start]):
            v = values[start]
            out.append((start, t, tuple(int(x) for x in v) if v.ndim else v.item()))
            start = t
    return out


def _sign(x) -> int:
    return 1 if x > 0 else (-1 if x < 0 else 0)


def _round_half_away(x: float) -> int:
    # READING: the page writes ``round(...)`` without saying how ties (x.5) go. Ties do occur
    # with integer frames (e.g. vlm_frame 1, T 2, T_ref 3 gives 0.5). Python's round() and
    # numpy.round() go to even, C++ std::round/lround go away from zero. Taken here: half away
    # from zero (std::lround), to be confirmed on the page.
    return int(math.floor(x + 0.5)) if x >= 0 else -int(math.floor(-x + 0.5))


# --------------------------------------------------------------------------------------------
# 1. Motion segmentation.
# --------------------------------------------------------------------------------------------


def effective_window(n_frames: int, window: int) -> int:
    """Step 1.1: ``w`` if ``T >= w``, else the largest odd number ``<= T``."""
    if n_frames >= window:
        # READING: an even configured ``w`` with ``T >= w`` stays even here (the page says
        # ``we = w``); scipy accepts even windows, but "central coefficients" are not defined
        # for them on the page. The presets are all odd.
        return window
    return n_frames if n_frames % 2 == 1 else n_frames - 1


def smooth_positions(pos: np.ndarray, window: int, polyorder: int) -> np.ndarray:
    """Step 1.1: Savitzky-Golay per axis, ``mode="interp"``, or a copy when too short."""
    pos = np.asarray(pos, dtype=np.float64)
    n_frames = pos.shape[0]
    we = effective_window(n_frames, window)
    out = pos.copy()
    if we < 3 or we <= polyorder:
        return out
    for axis in range(pos.shape[1]):
        out[:, axis] = savgol_filter(pos[:, axis], we, polyorder, mode="interp")
    return out


def velocity(smoothed: np.ndarray, velocity_interval: float) -> np.ndarray:
    """Step 1.2: ``v[0] = 0``, ``v[t] = (s[t] - s[t-1]) / velocity_interval``."""
    v = np.zeros_like(smoothed, dtype=np.float64)
    v[1:] = (smoothed[1:] - smoothed[:-1]) / velocity_interval
    return v


def averaged_velocity(v: np.ndarray, window: int) -> np.ndarray:
    """Step 1.3: moving average of width ``m = window // 2`` with numpy's ``mode="same"``."""
    m = window // 2
    n_frames = v.shape[0]
    if m >= 2 and n_frames >= m:
        kernel = np.ones(m) / m
        return np.stack([np.convolve(v[:, axis], kernel, mode="same") for axis in range(v.shape[1])], axis=1)
    return v.copy()


def axis_labels(a: np.ndarray, theta) -> np.ndarray:
    """Step 1.4: ``+1`` above ``theta``, ``-1`` below ``-theta``, else ``0`` (int8)."""
    theta = np.asarray(theta, dtype=np.float64)
    labels = np.zeros(a.shape, dtype=np.int8)
    labels[a > theta] = 1
    labels[a < -theta] = -1
    return labels


def axis_boundaries(labels_axis: np.ndarray, min_segment: int) -> list[int]:
    """Step 1.5: start frames ``> 0`` of the runs at least ``min_segment`` long.

    READING: a dropped short run is not merged into its neighbours before the runs are
    listed (DESIGN: "dropped, not merged"), so in ``+1 x30, 0 x5, +1 x30`` the second ``+1`` run
    still gives a boundary at its own start (frame 35), not at 30.
    """
    return [start for start, end, _ in runs(labels_axis) if end - start >= min_segment and start > 0]


def merge_boundaries(per_axis: list[list[int]], n_frames: int, min_gap: int) -> list[int]:
    """Step 1.6: ``[0, kept..., T]`` from the sorted union of the axes' boundaries."""
    candidates = sorted(set().union(*[set(b) for b in per_axis]))
    kept = [0]
    previous_kept = 0
    for b in candidates:
        if b - previous_kept < min_gap:
            continue
        kept.append(b)
        previous_kept = b
    # READING: the final T is appended without a gap test (only walked boundaries are tested),
    # so a last kept boundary may lie closer than min_gap to T when min_segment < min_gap.
    kept.append(n_frames)
    return kept


def segment_signature(labels_segment: np.ndarray, stable_fraction: float) -> tuple[int, ...]:
    """Step 1.7 for one segment: per axis 0 if >= stable_fraction of frames are 0, else the
    sign of (count(+1) - count(-1))."""
    n = labels_segment.shape[0]
    signature = []
    for axis in range(labels_segment.shape[1]):
        column = labels_segment[:, axis]
        zeros = int(np.count_nonzero(column == 0))
        # READING: the fraction is computed as a double quotient, zeros / n >= stable_fraction
        # (not zeros >= stable_fraction * n; the two can differ in the last bit).
        if zeros / n >= stable_fraction:
            signature.append(0)
        else:
            signature.append(_sign(int(np.count_nonzero(column == 1)) - int(np.count_nonzero(column == -1))))
    return tuple(signature)


def segments_from_boundaries(
    labels: np.ndarray, boundaries: list[int], stable_fraction: float
) -> list[tuple[int, int, tuple]]:
    """Step 1.7: signatures of ``[b_i, b_{i+1})``, then adjacent equal signatures merged.

    READING: a merged segment keeps the common signature of its parts; it is not recomputed
    over the merged frames (which could give another result with the 60 % rule).
    """
    merged: list[list] = []
    for start, end in zip(boundaries[:-1], boundaries[1:]):
        signature = segment_signature(labels[start:end], stable_fraction)
        if merged and merged[-1][2] == signature:
            merged[-1][1] = end
        else:
            merged.append([start, end, signature])
    return [(s, e, sig) for s, e, sig in merged]


def group_phases(segments: list[tuple[int, int, tuple]]) -> list[tuple[int, int, tuple]]:
    """Step 1.8: grow phases; a moving segment joins a moving phase unless some axis has
    opposite non-zero signs against the phase's accumulated signature."""
    phases: list[list] = []
    for start, end, signature in segments:
        stable = all(x == 0 for x in signature)
        if phases:
            current = phases[-1]
            current_stable = all(x == 0 for x in current[2])
            if stable and current_stable:
                current[1] = end
                continue
            if not stable and not current_stable and not any(signature[k] * current[2][k] < 0 for k in range(3)):
                current[1] = end
                current[2] = tuple(current[2][k] if current[2][k] != 0 else signature[k] for k in range(3))
                continue
        phases.append([start, end, tuple(signature)])
    return [(s, e, sig) for s, e, sig in phases]


def subtle_runs(
    smoothed: np.ndarray, p0: int, p1: int, half_window: int, range_fraction: float, min_segment: int
) -> list[tuple[int, int, tuple]]:
    """Step 1.9 for one stable phase ``[p0, p1)`` with ``p1 - p0 >= min_segment``."""
    working_range = smoothed.max(axis=0) - smoothed.min(axis=0)
    per_frame = np.zeros((p1 - p0, 3), dtype=np.int8)
    for t in range(p0, p1):
        lo = max(p0, t - half_window)
        hi = min(p1 - 1, t + half_window)
        for axis in range(3):
            d = smoothed[hi, axis] - smoothed[lo, axis]
            # docs/labelling.md: an axis with a working range of at most 1e-9 m never triggers.
            if working_range[axis] > 1e-9 and abs(d) > range_fraction * working_range[axis]:
                per_frame[t - p0, axis] = 2 * _sign(d)
    pieces = [(p0 + s, p0 + e, sig) for s, e, sig in runs(per_frame)]
    return absorb_short_runs(pieces, min_segment)


def absorb_short_runs(pieces, min_segment: int) -> list[tuple[int, int, tuple]]:
    """Step 1.9, second half: absorb every run shorter than ``min_segment`` (slow or not),
    then merge adjacent runs with equal signatures.

    READING: done as a left-to-right walk that re-tests lengths after each absorption: a
    short run at index i > 0 extends the run before it (which by then is always long); a
    short first run is absorbed by the next run (whatever that run's length), and the
    combined run, now first, is tested again. So ``A x10, B x12, C x30`` (min 20) gives
    ``B x22, C x30``, not ``C x52``.
    """
    pieces = [[s, e, tuple(sig)] for s, e, sig in pieces]
    i = 0
    while i < len(pieces):
        start, end, _ = pieces[i]
        if end - start < min_segment and len(pieces) > 1:
            if i > 0:
                pieces[i - 1][1] = end
                del pieces[i]
            else:
                pieces[1][0] = start
                del pieces[0]
            continue
        i += 1
    merged: list[list] = []
    for start, end, signature in pieces:
        if merged and merged[-1][2] == signature:
            merged[-1][1] = end
        else:
            merged.append([start, end, signature])
    return [(s, e, tuple(sig)) for s, e, sig in merged]


def build_timeline(
    smoothed: np.ndarray, phases: list[tuple[int, int, tuple]], config: dict
) -> list[tuple[int, int, tuple, int]]:
    """Step 1.10: ``(start, end, signature, phase_index)`` intervals covering the demo."""
    timeline = []
    for index, (p0, p1, signature) in enumerate(phases):
        stable = all(x == 0 for x in signature)
        if stable and p1 - p0 >= config["min_segment"]:
            for start, end, sub in subtle_runs(
                smoothed, p0, p1, config["subtle_half_window"], config["subtle_range_fraction"], config["min_segment"]
            ):
                timeline.append((start, end, sub, index))
        else:
            timeline.append((p0, p1, signature, index))
    return timeline


def segment_motion(eef_pos: np.ndarray, config: dict) -> dict:
    """Section 1 on one demo; returns the section-1 keys of the result."""
    n_frames = eef_pos.shape[0]
    smoothed = smooth_positions(eef_pos, config["window"], config["polyorder"])
    v = velocity(smoothed, config["velocity_interval"])
    a = averaged_velocity(v, config["window"])
    labels = axis_labels(a, config["theta"])
    per_axis = [axis_boundaries(labels[:, axis], config["min_segment"]) for axis in range(3)]
    boundaries = merge_boundaries(per_axis, n_frames, config["min_boundary_gap"])
    segments = segments_from_boundaries(labels, boundaries, config["stable_fraction"])
    phases = group_phases(segments)
    timeline = build_timeline(smoothed, phases, config)
    moving = np.zeros(n_frames, dtype=bool)
    for start, end, signature, _ in timeline:
        moving[start:end] = any(x != 0 for x in signature)
    # Step 1.11: the onset speed, from the short window and the true frame interval.
    onset = velocity(smooth_positions(eef_pos, config["onset_window"], config["polyorder"]), config["frame_interval"])

    def spans(items):
        return np.array([[s, e] for s, e, *_ in items], dtype=np.int64).reshape(-1, 2)

    def sigs(items):
        return np.array([sig for _, _, sig, *_ in items], dtype=np.int8).reshape(-1, 3)

    return {
        "smoothed": smoothed,
        "velocity": v,
        "averaged_velocity": a,
        "axis_labels": labels,
        "boundaries": np.array(boundaries, dtype=np.int64),
        "segments": spans(segments),
        "segment_signatures": sigs(segments),
        "phases": spans(phases),
        "phase_signatures": sigs(phases),
        "timeline": spans(timeline),
        "timeline_signatures": sigs(timeline),
        "timeline_phase": np.array([p for *_, p in timeline], dtype=np.int64),
        "moving": moving,
        "onset_speed": np.linalg.norm(onset, axis=1),
    }


# --------------------------------------------------------------------------------------------
# 2. Gripper timeline.
# --------------------------------------------------------------------------------------------


def gripper_frame_labels(width: np.ndarray, command: np.ndarray | None, config: dict) -> np.ndarray:
    """Steps 2.1-2.3: raw labels, command mask (or set-point mask), gap fill (int8)."""
    n_frames = width.shape[0]
    threshold = config["change_threshold"]
    labels = np.zeros(n_frames, dtype=np.int8)
    for t in range(1, n_frames):
        change = width[t] - width[t - 1]
        if change > threshold:
            labels[t] = OPENING
        elif change < -threshold:
            labels[t] = CLOSING

    if command is not None:
        if config["mask_setpoint_frames"]:
            # READING: the set-point follows the inputs' convention (-1 open, +1 closed), so a
            # rising command asks for closing and a falling one for opening; frame 0 (no
            # previous frame) keeps its label (it is none anyway).
            for t in range(1, n_frames):
                change = command[t] - command[t - 1]
                if change > 0 and labels[t] == OPENING:
                    labels[t] = NONE
                elif change < 0 and labels[t] == CLOSING:
                    labels[t] = NONE
        else:
            closed = command > 0
            for start, end, is_closed in runs(closed):
                for t in range(start, end):
                    if is_closed and labels[t] == OPENING:
                        labels[t] = NONE
                    elif not is_closed and labels[t] == CLOSING:
                        labels[t] = NONE

    filled = labels.copy()
    for start, end, value in runs(labels):
        if value != NONE or start == 0 or end == n_frames:
            continue
        if end - start <= config["fill_gap"] and labels[start - 1] == labels[end]:
            filled[start:end] = labels[start - 1]
    return filled


def _merge_hiccups(intervals: list[dict], max_open: int) -> list[dict]:
    # READING: applied before merge_idle_gaps (the order the page lists them), as a left-to-
    # right walk; a merged closing can start a new closing/opening/closing triple.
    intervals = [dict(iv) for iv in intervals]
    i = 0
    while i + 2 < len(intervals):
        a, b, c = intervals[i], intervals[i + 1], intervals[i + 2]
        if (
            a["kind"] == CLOSING
            and b["kind"] == OPENING
            and c["kind"] == CLOSING
            and b["end"] - b["start"] <= max_open
            and a["end"] == b["start"]
            and b["end"] == c["start"]
        ):
            a["end"] = c["end"]
            del intervals[i + 1 : i + 3]
            continue
        i += 1
    return intervals


def _merge_idle_gaps(intervals: list[dict], width: np.ndarray, max_gap: int, max_reversal: float) -> list[dict]:
    # READING: "two same-kind intervals" are neighbours in the interval list; "the value at
    # the end of the first interval" is width[first.end - 1] (its last frame); the gap is
    # [first.end, second.start); "by more than" is strict.
    intervals = [dict(iv) for iv in intervals]
    i = 0
    while i + 1 < len(intervals):
        a, b = intervals[i], intervals[i + 1]
        if a["kind"] == b["kind"] and b["start"] - a["end"] <= max_gap:
            reference = width[a["end"] - 1]
            gap = width[a["end"] : b["start"]]
            if a["kind"] == CLOSING:
                reversed_ = np.any(gap - reference > max_reversal)
            else:
                reversed_ = np.any(reference - gap > max_reversal)
            if not reversed_:
                a["end"] = b["end"]
                del intervals[i + 1]
                continue
        i += 1
    return intervals


def gripper_timeline(gripper_qpos: np.ndarray, command: np.ndarray | None, speed: np.ndarray, config: dict) -> dict:
    """Section 2 on one demo. ``speed`` is the 3-D norm of the step-1.2 velocity."""
    n_frames = gripper_qpos.shape[0]
    width = gripper_qpos[:, 0] - gripper_qpos[:, 1]
    labels = gripper_frame_labels(width, command, config)

    # Step 4.
    intervals = [{"start": s, "end": e, "kind": int(k), "sentinel": False} for s, e, k in runs(labels) if k != NONE]
    if config["merge_hiccups"]:
        intervals = _merge_hiccups(intervals, config["hiccup_max_open"])
    if config["merge_idle_gaps"]:
        intervals = _merge_idle_gaps(intervals, width, config["idle_gap_max"], config["idle_reversal_max"])

    # Step 4, jitter. READING: "moves the fingers" = |width[end-1] - width[start-1]|.
    intervals = [iv for iv in intervals if abs(width[iv["end"] - 1] - width[iv["start"] - 1]) >= config["min_travel"]]

    # Step 4, one interval per command run. READING: the command run of an interval is the run
    # holding its start frame; "the last kept interval" is the last one this walk kept.
    binary = command is not None and not config["mask_setpoint_frames"]
    if binary:
        closed = np.asarray(command) > 0
        run_of = np.concatenate([[0], np.cumsum(closed[1:] != closed[:-1])])
        kept = []
        for iv in intervals:
            if kept and kept[-1]["kind"] == iv["kind"] and run_of[kept[-1]["start"]] == run_of[iv["start"]]:
                continue
            kept.append(iv)
        intervals = kept

    # Step 5.
    kept = []
    for iv in intervals:
        if iv["kind"] == CLOSING and iv["end"] - iv["start"] < config["min_closing"]:
            # READING (keep_large_short): "its width changes by" = |width[end-1] -
            # width[start-1]|, the sum of the per-frame changes of its frames (start >= 1
            # always, frame 0 being none).
            travel = abs(width[iv["end"] - 1] - width[iv["start"] - 1])
            # READING: "confirmed by the command": the binary command is closed at the
            # closing's first frame.
            confirmed = config["keep_large_short"] or (binary and bool(np.asarray(command)[iv["start"]] > 0))
            if not (confirmed and travel >= config["large_short_min_travel"]):
                continue
        kept.append(iv)
    intervals = kept

    # Step 6.
    kept = []
    i = 0
    while i < len(intervals):
        a = intervals[i]
        if a["kind"] == CLOSING and i + 1 < len(intervals) and intervals[i + 1]["kind"] == OPENING:
            b = intervals[i + 1]
            moving_frames = int(np.count_nonzero(speed[a["end"] : b["start"]] > config["moving_speed"]))
            if (
                b["start"] - a["start"] < config["correction_window"]
                and moving_frames < config["correction_min_moving"]
            ):
                i += 2
                continue
        kept.append(a)
        i += 1
    intervals = kept

    # Step 7. READING: "starts closed" is the binary command's value at frame 0 (> 0).
    first_closing = next((i for i, iv in enumerate(intervals) if iv["kind"] == CLOSING), None)
    if binary and np.asarray(command)[0] > 0:
        pass
    elif first_closing is None:
        intervals = []
    else:
        intervals = intervals[first_closing:]

    # Step 8. final_closed is recorded for every demo from the last width (page revision of
    # f8edc00; it used to be defined only for the no-interval case).
    # A demo that ends holding gets no release (the authors' 1-frame sentinel opening is a
    # reference-mode rule only): nothing is appended.
    # Step 9: command snap. With a binary command, a non-sentinel interval whose kind agrees
    # with the command at its first frame starts at the first frame of that command run, but
    # not before the end of the interval before it.
    if config["snap_to_command"] and not config["mask_setpoint_frames"] and command is not None:
        closed = np.asarray(command) > 0
        previous_end = 0
        for interval in intervals:
            start = interval["start"]
            if not interval["sentinel"] and (interval["kind"] == CLOSING) == bool(closed[start]):
                run_start = start
                for t in range(start - 1, previous_end - 1, -1):
                    if closed[t] != closed[start]:
                        break
                    run_start = t
                interval["start"] = run_start
            previous_end = interval["end"]
    final_closed = (
        bool(np.asarray(command)[n_frames - 1] > 0) if binary else bool(width[n_frames - 1] < config["closed_width"])
    )

    return {
        "gripper_width": width,
        "gripper_frame_labels": labels,
        "gripper_intervals": np.array([[iv["start"], iv["end"]] for iv in intervals], dtype=np.int64).reshape(-1, 2),
        "gripper_kinds": np.array([iv["kind"] for iv in intervals], dtype=np.int8),
        "gripper_sentinel": np.array([iv["sentinel"] for iv in intervals], dtype=bool),
        "final_closed": final_closed,
        "_intervals": intervals,
    }


# --------------------------------------------------------------------------------------------
# 3. Correspondence rules.
# --------------------------------------------------------------------------------------------


def source_frame(vlm_frame: int, n_frames: int, reference_length: int) -> int:
    """``round(vlm_frame * (T - 1) / (T_ref - 1))`` clipped to ``[0, T-1]``."""
    if reference_length <= 1:
        # READING: the page says "no scaling when T_ref is 0"; T_ref == 1 would divide by
        # zero, so it is treated like 0 here.
        frame = _round_half_away(float(vlm_frame))
    else:
        frame = _round_half_away(vlm_frame * (n_frames - 1) / (reference_length - 1))
    return min(max(frame, 0), n_frames - 1)


def _normalise_workflow(workflow) -> list[tuple[str, int, int]]:
    events = []
    for primitive, subtask, frame in workflow:
        name = EVENT_ALIASES.get(str(primitive), str(primitive))
        if name not in EVENT_CODES:
            raise ValueError(f"unknown event primitive {primitive!r}")
        events.append((name, int(subtask), int(frame)))
    return events


def object_lowest_point(pos: np.ndarray, quat: np.ndarray | None, config: dict) -> np.ndarray:
    """Per frame: the height of the lowest corner of the box of half-extents object_half_{x,y,z}
    about the object's centre, rotated with the object (the centre's without a quaternion or
    with all half-extents 0). Written as the eight corners, not the docs' closed form."""
    half = np.array([config["object_half_x"], config["object_half_y"], config["object_half_z"]])
    if quat is None or not half.any():
        return pos[:, 2].copy()
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * half
    # READING: a frame whose quaternion is zero (no orientation) falls back to its centre.
    return np.array(
        [
            p[2] + min((oracle_quat_to_rotation(q) @ c)[2] for c in corners) if np.abs(q).max() >= 1e-12 else p[2]
            for p, q in zip(pos, quat)
        ]
    )


def match_events(
    workflow,
    n_frames: int,
    reference_length: int,
    intervals: list[dict],
    timeline: list[tuple[int, int, tuple, int]] | np.ndarray,
    moving: np.ndarray,
    assignment: list | None = None,
    detach_onset: tuple[np.ndarray, float] | None = None,
    object_pos: np.ndarray | None = None,
    config: dict | None = None,
    object_quat: np.ndarray | None = None,
) -> dict:
    """Section 3. ``intervals`` is the final gripper interval list (dicts), ``timeline`` the
    ``(start, end, signature, ...)`` rows of step 1.10. Returns the event keys and flags.

    ``assignment`` (section 3a): per workflow event the interval (dict) a grasp or release
    takes, or None; when given it replaces the ordinal use of intervals, and a grasp or release
    given nothing is unmatched without a flag here (the alignment reported it).

    ``detach_onset``: ``(onset speed per frame, threshold)`` for the detach-at-onset rule;
    None is the authors' detach rule. ``object_pos`` (T, 3) with ``config`` turns on the
    object-aware rules."""
    flags: list[str] = []
    closings = [iv for iv in intervals if iv["kind"] == CLOSING]
    openings = [iv for iv in intervals if iv["kind"] == OPENING]

    if workflow is None:
        # Auto mode: a grasp per closing and a release per opening, in time order.
        # READING: on equal starts (a sentinel on the frame where a 1-frame closing starts,
        # possible only with min_closing <= 1) the grasp comes first; source frames are the
        # matched frames themselves.
        items = sorted(
            [(iv["start"], 0, "grasp") for iv in closings] + [(iv["start"], 1, "release") for iv in openings]
        )
        types = [EVENT_CODES[name] for _, _, name in items]
        frames = [start for start, _, _ in items]
        sources = list(frames)
        matched = [True] * len(items)
    else:
        events = _normalise_workflow(workflow)
        if not events:
            raise ValueError("workflow has no events")
        n_events = len(events)
        types = [EVENT_CODES[name] for name, _, _ in events]
        sources = [source_frame(f, n_frames, reference_length) for _, _, f in events]

        # Ordinal use of closings by grasps and openings by releases: each depends only on the
        # events of its own primitive, so it can be settled first (an interact looking ahead
        # at its release then reads the same opening without consuming it).
        used: list[dict | None] = [None] * n_events
        next_closing = next_opening = 0
        for i, (name, _, _) in enumerate(events):
            if assignment is not None:
                used[i] = assignment[i]
            elif name == "grasp" and next_closing < len(closings):
                used[i] = closings[next_closing]
                next_closing += 1
            elif name == "release" and next_opening < len(openings):
                used[i] = openings[next_opening]
                next_opening += 1

        timeline_rows = [(int(row[0]), int(row[1]), tuple(row[2])) for row in timeline]

        def interval_index_holding(frame: int) -> int:
            for index, (start, end, _) in enumerate(timeline_rows):
                if start <= frame < end:
                    return index
            raise AssertionError("timeline does not cover the demo")

        def is_moving_row(index: int) -> bool:
            return any(x != 0 for x in timeline_rows[index][2])

        frames: list[int] = []
        matched: list[bool] = []
        counts: dict[str, int] = {}
        for i, (name, subtask, _) in enumerate(events):
            counts[name] = counts.get(name, 0) + 1
            label = f"{name} #{counts[name]}"
            frame, reason = None, None
            if name == "grasp":
                if used[i] is not None:
                    frame = used[i]["start"]
                else:
                    reason = "no closing interval left"
            elif name == "release":
                if used[i] is not None:
                    frame = used[i]["start"]
                else:
                    reason = "no opening interval left"
            elif name == "detach":
                # READING: "the latest preceding matched grasp" skips unmatched grasps and
                # looks back over the whole workflow, not only the detach's subtask.
                grasp = next((j for j in range(i - 1, -1, -1) if events[j][0] == "grasp" and used[j] is not None), None)
                lift = None
                if grasp is not None and object_pos is not None:
                    z = object_lowest_point(object_pos, object_quat, config)
                    g, k = used[grasp]["start"], config["object_rise_frames"]
                    limit = next(
                        (
                            used[j]["start"]
                            for j in range(i + 1, n_events)
                            if events[j][0] == "release" and used[j] is not None
                        ),
                        n_frames,
                    )
                    lift = next(
                        (
                            t
                            for t in range(g, min(limit, n_frames - k))
                            if z[t] - z[g] > config["object_lift"] and z[t + k] - z[t] > config["object_rise"]
                        ),
                        None,
                    )
                if grasp is None:
                    reason = "no matched grasp before it"
                elif lift is not None:
                    frame = lift
                else:
                    closing = used[grasp]
                    e = min(closing["end"], n_frames - 1)
                    onset = None
                    if detach_onset is not None:
                        speed, threshold = detach_onset
                        limit = next(
                            (
                                used[j]["start"]
                                for j in range(i + 1, n_events)
                                if events[j][0] == "release" and used[j] is not None
                            ),
                            n_frames,
                        )
                        onset = next((t for t in range(e, limit) if speed[t] > threshold), None)
                    if onset is not None:
                        frame = onset
                    elif moving[e]:
                        frame = e
                    else:
                        g = closing["start"]
                        later = [t for t in range(g + 1, n_frames) if moving[t]]
                        frame = max(e, later[0]) if later else e
            elif name == "interact":
                release = next((j for j in range(i + 1, n_events) if events[j][0] == "release"), None)
                if release is None:
                    reason = "no release after it in the workflow"
                elif used[release] is None:
                    reason = "its release is not matched"
                else:
                    r = used[release]["start"]
                    index = interval_index_holding(r)
                    grasp = next(
                        (j for j in range(i - 1, -1, -1) if events[j][0] == "grasp" and used[j] is not None), None
                    )
                    goal = None
                    if object_pos is not None and config["goal_height"] > 0 and grasp is not None:
                        final = object_pos[-1]
                        low = object_lowest_point(object_pos, object_quat, config)
                        goal = next(
                            (
                                t
                                for t in range(used[grasp]["start"], r)
                                if np.hypot(*(object_pos[t, :2] - final[:2])) < config["goal_radius"]
                                and low[t] - low[-1] < config["goal_height"]
                            ),
                            None,
                        )
                    holder = None
                    if goal is not None:
                        frame = goal
                    elif is_moving_row(index):
                        holder = index
                    else:
                        before = [k for k in range(index - 1, -1, -1) if is_moving_row(k)]
                        if before:
                            holder = before[0]
                        else:
                            # READING: no moving interval before I: the interact is unmatched.
                            reason = "no moving interval before its release"
                    if holder is not None:
                        if config is not None and config.get("interact_at_slow_alignment"):
                            # Back over the slow-motion rows (+-2 on some axis, +-1 on none).
                            def slow(k):
                                sig = [abs(int(v)) for v in timeline_rows[k][2]]
                                return 1 not in sig and 2 in sig

                            while holder > 0 and slow(holder - 1):
                                holder -= 1
                        frame = timeline_rows[holder][0]
            elif name == "land":
                release = next(
                    (j for j in range(i - 1, -1, -1) if events[j][0] == "release" and used[j] is not None), None
                )
                if release is None:
                    reason = "no matched release before it"
                else:
                    opening = used[release]
                    # READING: "the next subtask" is the subtask of the first later event in
                    # the workflow whose subtask index differs; if there is none the land's
                    # subtask is the last one (subtask_end = T-1); if that next subtask has
                    # no matched grasp, subtask_end is T-1 as well.
                    nxt = next((events[j][1] for j in range(i + 1, n_events) if events[j][1] != subtask), None)
                    subtask_end = n_frames - 1
                    if nxt is not None:
                        grasp = next(
                            (
                                j
                                for j in range(n_events)
                                if events[j][1] == nxt and events[j][0] == "grasp" and used[j] is not None
                            ),
                            None,
                        )
                        if grasp is not None:
                            subtask_end = used[grasp]["start"] - 1
                    end = opening["end"]
                    if object_pos is not None:
                        z, r = object_pos[:, 2], used[release]["start"]
                        rest = next(
                            (t for t in range(r, n_frames) if z[t] - z[-1] <= config["object_rest_tolerance"]), None
                        )
                        end = end if rest is None else rest
                    frame = min(end, subtask_end)
            if frame is None:
                frames.append(sources[i])
                matched.append(False)
                if not (assignment is not None and name in ("grasp", "release")):
                    flags.append(f"{label}: {reason}")
            else:
                frames.append(int(frame))
                matched.append(True)

    # Strictly increasing in workflow order; a frame pushed past T-1 is clipped and flagged.
    for i in range(1, len(frames)):
        if frames[i] < frames[i - 1] + 1:
            frames[i] = frames[i - 1] + 1
            if frames[i] > n_frames - 1:
                frames[i] = n_frames - 1
                flags.append(f"event {i}: pushed past the last frame, clipped to {n_frames - 1}")

    return {
        "event_types": np.array(types, dtype=np.int8),
        "event_frames": np.array(frames, dtype=np.int64),
        "event_source_frames": np.array(sources, dtype=np.int64),
        "event_matched": np.array(matched, dtype=bool),
        "_flags": flags,
    }


# --------------------------------------------------------------------------------------------
# 3a. Time-aware alignment, by exhaustive search over every candidate.
# --------------------------------------------------------------------------------------------


def align_gripper_events(
    workflow, n_frames: int, reference_length: int, intervals: list[dict], width: np.ndarray, config: dict
) -> dict:
    """Section 3a. Enumerates every candidate (each grasp or release takes an interval of its
    kind or nothing, taken indices strictly increasing), prices each with the cost formula
    written out in full, and keeps the cheapest, ties (1e-9) to the lexicographically smallest
    choice vector. Slow on purpose: no dynamic programming, nothing shared with the core.

    Returns ``assignment`` (per workflow event: the interval dict or None), ``flags``,
    ``notes`` and ``cost``."""
    events = _normalise_workflow(workflow)
    last = n_frames - 1
    c = float(config["align_time_constant"])
    anchor_weight = float(config["align_anchor_weight"])
    miss, skip = float(config["align_miss_cost"]), float(config["align_skip_cost"])
    empty_cost = float(config["align_empty_cost"])
    state_cost = float(config["align_state_cost"])
    wanted_kind = {"grasp": CLOSING, "release": OPENING}

    # The demo's gripper state per frame: the kind of the last interval started by then.
    frames_t = np.arange(n_frames)
    demo_closed = np.zeros(n_frames, dtype=bool)
    for iv in intervals:  # later intervals overwrite earlier ones
        demo_closed[frames_t >= iv["start"]] = iv["kind"] == CLOSING

    # The grasps and releases, in workflow order: (workflow index, primitive, source frame).
    picks = [
        (i, name, source_frame(frame, n_frames, reference_length))
        for i, (name, _, frame) in enumerate(events)
        if name in wanted_kind
    ]

    def empty(iv: dict) -> bool:
        return iv["kind"] == CLOSING and width[min(iv["end"], last)] < config["align_empty_width"]

    def stretch(actual: float, expected: float) -> float:
        return abs(math.log((actual + c) / (expected + c)))

    def price(choice: tuple) -> float:
        taken = [(j, k) for j, k in enumerate(choice) if k is not None]
        total = miss * (len(choice) - len(taken)) + skip * (len(intervals) - len(taken))
        total += empty_cost * sum(1 for j, k in taken if picks[j][1] == "grasp" and empty(intervals[k]))
        # Anchors: (frame, expected frame, is an event).
        anchors = (
            [(0.0, 0.0, False)]
            + [(float(intervals[k]["start"]), float(picks[j][2]), True) for j, k in taken]
            + [(float(last), float(last), False)]
        )
        for (f0, s0, e0), (f1, s1, e1) in zip(anchors, anchors[1:]):
            total += (1.0 if (e0 and e1) else anchor_weight) * stretch(f1 - f0, s1 - s0)
        # The candidate's gripper state per frame: the primitive of the last taken event.
        held = np.zeros(n_frames, dtype=bool)
        for j, k in taken:
            held[frames_t >= intervals[k]["start"]] = picks[j][1] == "grasp"
        total += state_cost * int(np.count_nonzero(held != demo_closed)) / n_frames
        return total

    def candidates(j: int, after: int):
        if j == len(picks):
            yield ()
            return
        kind = wanted_kind[picks[j][1]]
        for k in range(after + 1, len(intervals)):
            if intervals[k]["kind"] == kind:
                for rest in candidates(j + 1, k):
                    yield (k,) + rest
        for rest in candidates(j + 1, after):
            yield (None,) + rest

    priced = [(price(choice), choice) for choice in candidates(0, -1)]
    least = min(cost for cost, _ in priced)
    big = len(intervals) + 1  # "nothing" sorts after every index
    cost, choice = min(
        ((cost, choice) for cost, choice in priced if cost <= least + 1e-9),
        key=lambda item: tuple(big if k is None else k for k in item[1]),
    )

    def label(i: int) -> str:
        name = events[i][0]
        return f"{name} #{sum(1 for e in events[: i + 1] if e[0] == name)}"

    flags = []
    for (i, name, _), k in zip(picks, choice):
        if k is None:
            kind = "closing" if name == "grasp" else "opening"
            flags.append(f"{label(i)}: no {kind} interval fits it")
    taken = [(picks[j], k) for j, k in enumerate(choice) if k is not None]
    for ((i0, _, s0), k0), ((i1, _, s1), k1) in zip(taken, taken[1:]):
        frames = intervals[k1]["start"] - intervals[k0]["start"]
        if stretch(frames, s1 - s0) > math.log(config["align_max_stretch"]):
            flags.append(f"{label(i1)}: {frames} frames after {label(i0)} where the workflow expects about {s1 - s0}")
    notes = []
    used = {k for k in choice if k is not None}
    for k, iv in enumerate(intervals):
        if k in used:
            continue
        kind = "closing" if iv["kind"] == CLOSING else "opening"
        note = f"extra {kind} [{iv['start']}, {iv['end']}) skipped"
        if empty(iv):
            note += " (closed on nothing)"
        if iv["sentinel"]:
            note += " (sentinel)"
        notes.append(note)
        # READING: "opened fully" is the width on the frame before the closing's start being
        # within empty_width of the demo's widest.
        opened = width[max(iv["start"] - 1, 0)] >= width.max() - config["align_empty_width"]
        if iv["kind"] == CLOSING and not empty(iv) and not iv["sentinel"] and opened:
            flags.append(
                f"more objects handled than the workflow describes: the closing "
                f"[{iv['start']}, {iv['end']}) holds something and no grasp takes it"
            )

    assignment: list[dict | None] = [None] * len(events)
    for (i, _, _), k in zip(picks, choice):
        assignment[i] = None if k is None else intervals[k]
    return {"assignment": assignment, "flags": flags, "notes": notes, "cost": cost}


# --------------------------------------------------------------------------------------------
# 4. Keyposes.
# --------------------------------------------------------------------------------------------


def oracle_quat_to_rotation(q) -> np.ndarray:
    """Rotation matrix of an ``xyzw`` quaternion by the textbook formula.

    READING: the quaternion is normalised first (the page does not say; recorded data are unit
    to about 1e-7).
    """
    q = np.asarray(q, dtype=np.float64)
    x, y, z, w = q / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def oracle_quat_to_r6d(q) -> np.ndarray:
    """6-D rotation ``[R[:,0]; R[:,1]]`` of ``xyzw`` quaternions, shape ``(..., 6)``."""
    q = np.asarray(q, dtype=np.float64)
    flat = q.reshape(-1, 4)
    out = np.empty((flat.shape[0], 6))
    for i, row in enumerate(flat):
        r = oracle_quat_to_rotation(row)
        out[i, :3] = r[:, 0]
        out[i, 3:] = r[:, 1]
    return out.reshape(q.shape[:-1] + (6,))


def _rotation_to_quat(r: np.ndarray) -> np.ndarray:
    """``xyzw`` quaternion of a rotation matrix (Shepperd's branches), with ``w >= 0``."""
    trace = r[0, 0] + r[1, 1] + r[2, 2]
    if trace > 0:
        s = 2.0 * math.sqrt(trace + 1.0)
        w = 0.25 * s
        x = (r[2, 1] - r[1, 2]) / s
        y = (r[0, 2] - r[2, 0]) / s
        z = (r[1, 0] - r[0, 1]) / s
    elif r[0, 0] >= r[1, 1] and r[0, 0] >= r[2, 2]:
        s = 2.0 * math.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2])
        w = (r[2, 1] - r[1, 2]) / s
        x = 0.25 * s
        y = (r[0, 1] + r[1, 0]) / s
        z = (r[0, 2] + r[2, 0]) / s
    elif r[1, 1] >= r[2, 2]:
        s = 2.0 * math.sqrt(1.0 + r[1, 1] - r[0, 0] - r[2, 2])
        w = (r[0, 2] - r[2, 0]) / s
        x = (r[0, 1] + r[1, 0]) / s
        y = 0.25 * s
        z = (r[1, 2] + r[2, 1]) / s
    else:
        s = 2.0 * math.sqrt(1.0 + r[2, 2] - r[0, 0] - r[1, 1])
        w = (r[1, 0] - r[0, 1]) / s
        x = (r[0, 2] + r[2, 0]) / s
        y = (r[1, 2] + r[2, 1]) / s
        z = 0.25 * s
    q = np.array([x, y, z, w])
    q /= np.linalg.norm(q)
    return -q if q[3] < 0 else q


def oracle_r6d_to_quat(r6d) -> np.ndarray:
    """``xyzw`` quaternions (w >= 0) from 6-D rotations by Gram-Schmidt, shape ``(..., 4)``."""
    r6d = np.asarray(r6d, dtype=np.float64)
    flat = r6d.reshape(-1, 6)
    out = np.empty((flat.shape[0], 4))
    for i, row in enumerate(flat):
        a1, a2 = row[:3], row[3:]
        b1 = a1 / np.linalg.norm(a1)
        b2 = a2 - np.dot(b1, a2) * b1
        b2 = b2 / np.linalg.norm(b2)
        b3 = np.cross(b1, b2)
        out[i] = _rotation_to_quat(np.stack([b1, b2, b3], axis=1))
    return out.reshape(r6d.shape[:-1] + (4,))


def pose_vector(eef_pos, eef_quat, gripper_qpos) -> np.ndarray:
    """The 11-D keypose ``[eef_pos(3), r6d(6), gripper_qpos(2)]`` of one frame."""
    return np.concatenate(
        [
            np.asarray(eef_pos, dtype=np.float64),
            oracle_quat_to_r6d(eef_quat),
            np.asarray(gripper_qpos, dtype=np.float64),
        ]
    )


def extract_keyposes(demo: dict, event_frames: np.ndarray) -> dict:
    """Section 4: keyposes at the event frames and the per-step stage / prev / next."""
    pos = np.asarray(demo["eef_pos"], dtype=np.float64)
    quat = np.asarray(demo["eef_quat"], dtype=np.float64)
    qpos = np.asarray(demo["gripper_qpos"], dtype=np.float64)
    joints = demo.get("joint_pos")
    n_frames = pos.shape[0]
    n_joints = 0 if joints is None else np.asarray(joints).shape[1]
    frames = [int(f) for f in event_frames]
    k = len(frames)

    keyposes = np.array([pose_vector(pos[f], quat[f], qpos[f]) for f in frames], dtype=np.float64).reshape(
        k, KEYPOSE_DIM
    )
    keypose_quat = np.array([quat[f] for f in frames], dtype=np.float64).reshape(k, 4)
    if joints is None:
        keypose_joint_pos = np.zeros((k, 0))
    else:
        joints = np.asarray(joints, dtype=np.float64)
        keypose_joint_pos = np.array([joints[f] for f in frames]).reshape(k, n_joints)

    start_pose = pose_vector(pos[0], quat[0], qpos[0])
    stage = np.zeros(n_frames, dtype=np.int64)
    prev_keypose = np.tile(start_pose, (n_frames, 1))
    next_keypose = np.tile(start_pose, (n_frames, 1))
    if k > 0:
        for t in range(n_frames):
            nxt = next((i for i, f in enumerate(frames) if f > t), k)
            nxt = min(nxt, k - 1)
            stage[t] = nxt
            next_keypose[t] = keyposes[nxt]
            prev_keypose[t] = keyposes[nxt - 1] if nxt > 0 else start_pose
    return {
        "keyposes": keyposes,
        "keypose_quat": keypose_quat,
        "keypose_joint_pos": keypose_joint_pos,
        "stage": stage,
        "prev_keypose": prev_keypose,
        "next_keypose": next_keypose,
    }


def oracle_normalise(keyposes_list) -> tuple[np.ndarray, np.ndarray]:
    """Per-dimension ``(lo, hi)`` over all keyposes of all (unflagged) demos given."""
    arrays = [np.asarray(k, dtype=np.float64).reshape(-1, KEYPOSE_DIM) for k in keyposes_list]
    stacked = np.concatenate(arrays, axis=0) if arrays else np.zeros((0, KEYPOSE_DIM))
    if stacked.shape[0] == 0:
        raise ValueError("no keyposes to normalise")
    return stacked.min(axis=0), stacked.max(axis=0)


def oracle_apply_norm(x, lo, hi) -> np.ndarray:
    """``2 (x - lo) / (hi - lo) - 1``; a channel with ``hi - lo < 1e-6`` becomes ``x - c``.

    READING: "the scale is 1 around the centre (hi + lo) / 2" is read as the half-range
    divisor being 1, i.e. ``x_n = (x - c) / 1``, the small-range analogue of
    ``x_n = (x - c) / ((hi - lo) / 2)``.
    """
    x = np.asarray(x, dtype=np.float64)
    lo = np.asarray(lo, dtype=np.float64)
    hi = np.asarray(hi, dtype=np.float64)
    span = hi - lo
    small = span < 1e-6
    safe = np.where(small, 1.0, span)
    return np.where(small, x - (hi + lo) / 2, 2 * (x - lo) / safe - 1)


def oracle_unapply_norm(x_n, lo, hi) -> np.ndarray:
    """Inverse of :func:`oracle_apply_norm`."""
    x_n = np.asarray(x_n, dtype=np.float64)
    lo = np.asarray(lo, dtype=np.float64)
    hi = np.asarray(hi, dtype=np.float64)
    span = hi - lo
    small = span < 1e-6
    return np.where(small, x_n + (hi + lo) / 2, (x_n + 1) * span / 2 + lo)


# --------------------------------------------------------------------------------------------
# The whole demo.
# --------------------------------------------------------------------------------------------


def check_demo(demo: dict) -> str | None:
    """The flag reason of an unusable demo (T == 0 or a non-finite value), else None."""
    pos = np.asarray(demo["eef_pos"])
    if pos.shape[0] == 0:
        return "eef_pos: empty demo (T == 0)"
    for name in ("eef_pos", "eef_quat", "gripper_qpos", "gripper_command", "joint_pos", "object_pos", "object_quat"):
        values = demo.get(name)
        if values is None:
            continue
        values = np.asarray(values, dtype=np.float64).reshape(pos.shape[0], -1)
        bad = np.flatnonzero(~np.all(np.isfinite(values), axis=1))
        if bad.size:
            return f"{name}: non-finite value at frame {int(bad[0])}"
    return None


def oracle_label_demo(
    demo: dict, config: dict, workflow: list[tuple[str, int, int]] | None, reference_length: int = 0
) -> dict:
    """Label one demo by docs/labelling.md.

    ``demo``: ``eef_pos (T,3)`` m, ``eef_quat (T,4)`` xyzw, ``gripper_qpos (T,2)`` m, optional
    ``gripper_command (T,)`` (-1 open, +1 closed), optional ``joint_pos (T,J)`` rad.
    ``config``: the fields of ``LabelConfig`` as a dict. ``workflow``: events in workflow
    order, ``(primitive, subtask_index, vlm_frame)``, or None for auto mode.
    ``reference_length``: ``T_ref`` of the demo the workflow was analysed on (0: no scaling).

    Returns the keys listed in the module's tests (see the brief); all index arrays int64,
    signatures and labels int8. ``flags`` (a list of str) holds the reasons the demo would be
    flagged. A demo with ``T == 0`` or a non-finite input returns only ``{"flags": [reason]}``.
    """
    reason = check_demo(demo)
    if reason is not None:
        return {"flags": [reason]}
    eef_pos = np.asarray(demo["eef_pos"], dtype=np.float64)
    n_frames = eef_pos.shape[0]
    for name, width in (("eef_quat", 4), ("gripper_qpos", 2)):
        if np.asarray(demo[name]).shape != (n_frames, width):
            raise ValueError(f"{name} has shape {np.asarray(demo[name]).shape}, expected ({n_frames}, {width})")
    command = demo.get("gripper_command")
    if command is not None:
        command = np.asarray(command, dtype=np.float64).reshape(n_frames)

    result = segment_motion(eef_pos, config)
    speed = np.linalg.norm(result["velocity"], axis=1)
    gripper = gripper_timeline(np.asarray(demo["gripper_qpos"], dtype=np.float64), command, speed, config)
    intervals = gripper.pop("_intervals")
    result.update(gripper)

    timeline_rows = [
        (int(s), int(e), tuple(int(x) for x in sig))
        for (s, e), sig in zip(result["timeline"], result["timeline_signatures"])
    ]
    # READING: a config without "matching" (older field sets) is the authors' ordinal mode.
    aligned = None
    if workflow is not None and config.get("matching", "ordinal") == "aligned":
        aligned = align_gripper_events(workflow, n_frames, reference_length, intervals, result["gripper_width"], config)
    detach_onset = (result["onset_speed"], config["onset_speed"]) if config["detach_at_onset"] else None
    object_pos, object_quat = demo.get("object_pos"), demo.get("object_quat")
    if object_pos is not None and config["object_events"]:
        object_pos = np.asarray(object_pos, dtype=np.float64).reshape(n_frames, 3)
        if object_quat is not None:
            object_quat = np.asarray(object_quat, dtype=np.float64).reshape(n_frames, 4)
    else:
        object_pos = object_quat = None
    events = match_events(
        workflow,
        n_frames,
        reference_length,
        intervals,
        timeline_rows,
        result["moving"],
        None if aligned is None else aligned["assignment"],
        detach_onset,
        object_pos,
        config,
        object_quat,
    )
    flags = (aligned["flags"] if aligned is not None else []) + events.pop("_flags")
    result["notes"] = aligned["notes"] if aligned is not None else []
    if not intervals:
        # READING: "the flag reason of a constant gripper says which of the two it was" is
        # applied whenever no interval is left after step 7 (also when the gripper moved but
        # every interval was dropped, e.g. a lone correction pair), before the event flags.
        state = "closed" if result["final_closed"] else "open"
        flags.insert(0, f"gripper never opens or closes (it stays {state})")
    result.update(events)
    result.update(extract_keyposes(demo, result["event_frames"]))
    result["flags"] = flags
    return result
