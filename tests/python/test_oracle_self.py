"""Tests of the independent oracle (tests/python/oracle.py) on its own.

Each stage is checked on a small input whose answer was worked out by hand (the working is in
the comments), then the whole oracle is run on scripted synthetic demos whose event frames are
known by construction (keypose.sim.synthetic).
"""

from __future__ import annotations

import importlib
import sys
import types
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
import oracle  # noqa: E402

_SOURCE = Path(__file__).resolve().parents[2] / "python" / "keypose"


def _package_module(name: str):
    """``keypose.<name>``, from the installed package or, when that cannot be imported (the
    compiled core not built yet), straight from the source tree under a private package name
    (config.py and sim/synthetic.py are pure Python)."""
    try:
        return importlib.import_module(f"keypose.{name}")
    except ImportError:
        private = "_keypose_source_for_oracle_tests"
        if private not in sys.modules:
            package = types.ModuleType(private)
            package.__path__ = [str(_SOURCE)]
            sys.modules[private] = package
        return importlib.import_module(f"{private}.{name}")


config_module = _package_module("config")
synthetic = _package_module("sim.synthetic")


def cfg(name: str = "square", **overrides) -> dict:
    return config_module.preset(name, **overrides).to_dict()


def rows(items):
    return [(int(s), int(e), tuple(int(x) for x in sig)) for s, e, sig in items]


# --------------------------------------------------------------------------------------------
# 1. Motion segmentation.
# --------------------------------------------------------------------------------------------


def test_effective_window():
    assert oracle.effective_window(100, 41) == 41
    assert oracle.effective_window(41, 41) == 41
    assert oracle.effective_window(40, 41) == 39  # largest odd <= 40
    assert oracle.effective_window(7, 41) == 7
    assert oracle.effective_window(2, 41) == 1


def test_smoothing_short_demo_uses_window_five_with_polynomial_edges():
    # T = 6 < w = 41, so we = 5, polyorder 2. Interior frames 2, 3 use the central weights
    # (-3, 12, 17, 12, -3) / 35; the edge frames are the quadratics fitted to the first/last 5
    # samples. For x = [0, 0, 0, 1, 0, 0]:
    #   first 5 samples y = [0, 0, 0, 1, 0] at u = -2..2: b = sum(u y)/10 = 1/10;
    #   5a + 10c = 1, 10a + 34c = 1  ->  c = -1/14, a = 12/35.
    #   s[0] = a - 2b + 4c = -1/7, s[1] = a - b + c = 6/35, s[2] = a = 12/35.
    #   last 5 samples y = [0, 0, 1, 0, 0]: b = 0, c = -1/7, a = 17/35.
    #   s[3] = 17/35, s[4] = a + c = 12/35, s[5] = a + 4c = -3/35.
    pos = np.zeros((6, 3))
    pos[3, 0] = 1.0
    smoothed = oracle.smooth_positions(pos, 41, 2)
    expected = np.array([-1 / 7, 6 / 35, 12 / 35, 17 / 35, 12 / 35, -3 / 35])
    np.testing.assert_allclose(smoothed[:, 0], expected, atol=1e-12)
    np.testing.assert_allclose(smoothed[:, 1:], 0.0, atol=1e-15)


def test_smoothing_too_short_copies_and_window_three_is_exact():
    pos = np.array([[0.0, 1.0, 2.0], [5.0, -1.0, 0.5]])
    np.testing.assert_array_equal(oracle.smooth_positions(pos, 41, 2), pos)  # we = 1 < 3
    # we = 3 with polyorder 2: the quadratic through 3 points reproduces them.
    pos3 = np.array([[0.0, 1.0, 2.0], [5.0, -1.0, 0.5], [1.0, 1.0, 7.0]])
    np.testing.assert_allclose(oracle.smooth_positions(pos3, 41, 2), pos3, atol=1e-12)
    # we <= polyorder: copied.
    np.testing.assert_array_equal(oracle.smooth_positions(pos3, 41, 3), pos3)


def test_velocity_first_sample_zero_and_interval():
    s = np.array([[0.0, 0, 0], [0.1, 0, 0], [0.3, 0, -0.02]])
    v = oracle.velocity(s, 0.04)
    np.testing.assert_allclose(v, [[0, 0, 0], [2.5, 0, 0], [5.0, 0, -0.5]], atol=1e-12)


def test_moving_average_even_width_reaches_one_further_back():
    # w = 9 -> m = 4: a[t] = (v[t-2] + v[t-1] + v[t] + v[t+1]) / 4, zeros outside.
    v = np.zeros((8, 3))
    v[:, 0] = np.arange(8.0)
    a = oracle.averaged_velocity(v, 9)
    # a[0] = (0+0+0+1)/4, a[1] = (0+0+1+2)/4, a[2] = (0+1+2+3)/4, ..., a[7] = (5+6+7+0)/4
    np.testing.assert_allclose(a[:, 0], [0.25, 0.75, 1.5, 2.5, 3.5, 4.5, 5.5, 4.5])
    # w = 10 -> m = 5 (odd): centred, a[t] = sum(v[t-2 .. t+2]) / 5.
    a5 = oracle.averaged_velocity(v, 10)
    np.testing.assert_allclose(a5[:, 0], [0.6, 1.2, 2.0, 3.0, 4.0, 5.0, 4.4, 3.6])
    # Skipped when T < m (m = 20 here) or m < 2.
    np.testing.assert_array_equal(oracle.averaged_velocity(v, 41), v)
    np.testing.assert_array_equal(oracle.averaged_velocity(v, 3), v)


def test_axis_labels_are_strict():
    a = np.array([[0.05, -0.02, 0.03], [-0.036, 0.015, -0.0301], [0.035, 0.0, -0.03]])
    labels = oracle.axis_labels(a, (0.035, 0.015, 0.030))
    assert labels.dtype == np.int8
    np.testing.assert_array_equal(labels, [[1, -1, 0], [-1, 0, -1], [0, 0, 0]])


def test_axis_boundaries_drop_short_runs_without_merging():
    # runs: 0 [0,25) | +1 [25,55) | 0 [55,60) short | +1 [60,90) | -1 [90,100) short | 0 [100,125)
    labels = np.array([0] * 25 + [1] * 30 + [0] * 5 + [1] * 30 + [-1] * 10 + [0] * 25)
    assert oracle.axis_boundaries(labels, 20) == [25, 60, 100]
    assert oracle.axis_boundaries(labels, 5) == [25, 55, 60, 90, 100]
    assert oracle.axis_boundaries(np.zeros(50, dtype=int), 20) == []


def test_boundary_gap_drops_relative_to_previous_kept():
    # union 5, 15, 30, 33, 41, 50: 5 (5 from 0) dropped; 15 kept; 30 kept; 33 (3 from 30)
    # dropped; 41 kept (11 from 30, although only 8 from the dropped 33); 50 (9 from 41) dropped.
    merged = oracle.merge_boundaries([[15, 50], [30, 5], [33, 41, 30]], 100, 10)
    assert merged == [0, 15, 30, 41, 100]
    assert oracle.merge_boundaries([[], [], []], 7, 10) == [0, 7]
    assert oracle.merge_boundaries([[10], [], []], 100, 10) == [0, 10, 100]  # 10 - 0 >= 10


def test_segment_signature_sixty_percent_and_tie():
    labels = np.zeros((10, 3), dtype=np.int8)
    labels[:4, 0] = 1  # x: 6 zeros (60 %) -> stable 0, even with 4 x +1
    labels[:3, 1] = 1  # y: 5 zeros, 3 x +1, 2 x -1 -> +1
    labels[3:5, 1] = -1
    labels[:3, 2] = 1  # z: 4 zeros, 3 x +1, 3 x -1 -> tie -> 0
    labels[3:6, 2] = -1
    assert oracle.segment_signature(labels, 0.6) == (0, 1, 0)
    labels[:, 0] = [1, -1, -1, -1, -1, 0, 0, 0, 0, 0]  # 5 zeros (50 %): -1 wins 4 to 1
    assert oracle.segment_signature(labels, 0.6) == (-1, 1, 0)


def test_segments_merge_equal_neighbours():
    labels = np.zeros((30, 3), dtype=np.int8)
    labels[0:20, 0] = 1
    labels[20:30, 1] = -1
    segments = oracle.segments_from_boundaries(labels, [0, 10, 20, 30], 0.6)
    assert segments == [(0, 20, (1, 0, 0)), (20, 30, (0, -1, 0))]


def test_phase_reversal_split_against_accumulated_signature():
    segments = [
        (0, 10, (1, 0, 0)),
        (10, 20, (0, 1, 0)),
        (20, 30, (-1, 1, 0)),
        (30, 40, (0, 0, 0)),
        (40, 50, (0, 0, -1)),
        (50, 60, (0, 0, 1)),
    ]
    phases = oracle.group_phases(segments)
    # (0,1,0) joins (1,0,0) -> phase signature (1,1,0); (-1,1,0) does not conflict with the
    # previous segment (0,1,0) but reverses x against the accumulated (1,1,0) -> new phase.
    # Stable never joins moving; z reverses at 50.
    assert phases == [
        (0, 20, (1, 1, 0)),
        (20, 30, (-1, 1, 0)),
        (30, 40, (0, 0, 0)),
        (40, 50, (0, 0, -1)),
        (50, 60, (0, 0, 1)),
    ]


def test_subtle_motion_per_frame_and_absorption():
    # Phase [0, 12), h = 1, range_x = 3 -> threshold 0.3; d(t) = s[t+1] - s[t-1] (clipped):
    # t:    0 1 2 3 4 5 6 7 8 9 10 11
    # s_x:  0 0 0 0 0 1 2 3 3 3 3  3
    # d:    0 0 0 0 1 2 2 1 0 0 0  0   -> x: 0 0 0 0 2 2 2 2 0 0 0 0
    s = np.zeros((12, 3))
    s[:, 0] = [0, 0, 0, 0, 0, 1, 2, 3, 3, 3, 3, 3]
    assert oracle.subtle_runs(s, 0, 12, 1, 0.1, 4) == [(0, 4, (0, 0, 0)), (4, 8, (2, 0, 0)), (8, 12, (0, 0, 0))]
    # min_segment 5: the short first run is absorbed by the next (-> [0,8) slow), then the
    # short last (still) run by the previous one: every short run, slow or not.
    assert oracle.subtle_runs(s, 0, 12, 1, 0.1, 5) == [(0, 12, (2, 0, 0))]
    # Downwards gives -2; |d| equal to the threshold is not slow (strict).
    assert oracle.subtle_runs(-s, 0, 12, 1, 0.1, 4)[1] == (4, 8, (-2, 0, 0))
    # Threshold 1/3 * 3 = 1: |d| = 1 (t = 4, 7) is not slow, only t = 5, 6 are.
    assert oracle.subtle_runs(s, 0, 12, 1, 1 / 3, 2) == [(0, 5, (0, 0, 0)), (5, 7, (2, 0, 0)), (7, 12, (0, 0, 0))]
    assert oracle.subtle_runs(s, 0, 12, 1, 1 / 3, 4) == [(0, 12, (0, 0, 0))]  # [5,7) absorbed
    assert oracle.subtle_runs(s, 0, 12, 1, 2 / 3, 1) == [(0, 12, (0, 0, 0))]  # |d| <= 2


def test_absorb_short_runs_walk():
    a, b, c = (1, 0, 0), (0, 2, 0), (0, 0, -2)
    assert oracle.absorb_short_runs([(0, 10, a), (10, 22, b), (22, 52, c)], 20) == [(0, 22, b), (22, 52, c)]
    assert oracle.absorb_short_runs([(0, 30, a), (30, 35, b), (35, 40, c), (40, 70, a)], 20) == [(0, 70, a)]
    assert oracle.absorb_short_runs([(5, 9, a)], 20) == [(5, 9, a)]


def test_timeline_subdivides_only_long_stable_phases():
    s = np.zeros((12, 3))
    s[:, 0] = [0, 0, 0, 0, 0, 1, 2, 3, 3, 3, 3, 3]
    config = dict(min_segment=4, subtle_half_window=1, subtle_range_fraction=0.1)
    assert oracle.build_timeline(s, [(0, 12, (0, 0, 0))], config) == [
        (0, 4, (0, 0, 0), 0),
        (4, 8, (2, 0, 0), 0),
        (8, 12, (0, 0, 0), 0),
    ]
    assert oracle.build_timeline(s, [(0, 3, (0, 0, 0)), (3, 12, (1, 0, 0))], config) == [
        (0, 3, (0, 0, 0), 0),
        (3, 12, (1, 0, 0), 1),
    ]


def _still_demo(pos: np.ndarray, width: float = 0.08) -> dict:
    n = len(pos)
    return {
        "eef_pos": pos,
        "eef_quat": np.tile([1.0, 0.0, 0.0, 0.0], (n, 1)),
        "gripper_qpos": np.tile([width / 2, -width / 2], (n, 1)),
    }


def test_segmentation_end_to_end_on_unsmoothed_ramp():
    # window 1: no smoothing (we = 1), no averaging (m = 0). x moves 0.01 per frame on frames
    # 31..70 -> v = 0.2 m/s there with dt 0.05 -> labels +1 on [31, 71).
    pos = np.zeros((100, 3))
    pos[:, 0] = np.clip(np.arange(100) - 30, 0, 40) * 0.01
    config = cfg("custom", window=1, theta=(0.1, 0.1, 0.1))
    result = oracle.oracle_label_demo(_still_demo(pos), config, None)
    np.testing.assert_array_equal(result["boundaries"], [0, 31, 71, 100])
    np.testing.assert_array_equal(result["segments"], [[0, 31], [31, 71], [71, 100]])
    np.testing.assert_array_equal(result["segment_signatures"], [[0, 0, 0], [1, 0, 0], [0, 0, 0]])
    np.testing.assert_array_equal(result["phases"], [[0, 31], [31, 71], [71, 100]])
    np.testing.assert_array_equal(result["timeline"], [[0, 31], [31, 71], [71, 100]])
    np.testing.assert_array_equal(result["timeline_phase"], [0, 1, 2])
    expected_moving = np.zeros(100, dtype=bool)
    expected_moving[31:71] = True
    np.testing.assert_array_equal(result["moving"], expected_moving)
    # No gripper motion: no events, and the K == 0 conventions.
    assert result["keyposes"].shape == (0, 11)
    np.testing.assert_array_equal(result["stage"], np.zeros(100))
    start = oracle.pose_vector(pos[0], [1.0, 0, 0, 0], [0.04, -0.04])
    np.testing.assert_allclose(result["prev_keypose"], np.tile(start, (100, 1)))
    np.testing.assert_allclose(result["next_keypose"], np.tile(start, (100, 1)))
    assert result["final_closed"] is False
    assert result["flags"] == ["gripper never opens or closes (it stays open)"]


def test_result_keys_and_dtypes():
    d = synthetic.make_synthetic_demo(np.random.default_rng(0), kind="pick_place")
    result = oracle.oracle_label_demo(d, cfg(), synthetic.synthetic_workflow(d), len(d["eef_pos"]))
    n = len(d["eef_pos"])
    expected = {
        "smoothed": (np.float64, (n, 3)),
        "velocity": (np.float64, (n, 3)),
        "averaged_velocity": (np.float64, (n, 3)),
        "axis_labels": (np.int8, (n, 3)),
        "boundaries": (np.int64, None),
        "segments": (np.int64, None),
        "segment_signatures": (np.int8, None),
        "phases": (np.int64, None),
        "phase_signatures": (np.int8, None),
        "timeline": (np.int64, None),
        "timeline_signatures": (np.int8, None),
        "timeline_phase": (np.int64, None),
        "moving": (np.bool_, (n,)),
        "gripper_width": (np.float64, (n,)),
        "gripper_frame_labels": (np.int8, (n,)),
        "gripper_intervals": (np.int64, None),
        "gripper_kinds": (np.int8, None),
        "gripper_sentinel": (np.bool_, None),
        "event_types": (np.int8, (4,)),
        "event_frames": (np.int64, (4,)),
        "event_source_frames": (np.int64, (4,)),
        "event_matched": (np.bool_, (4,)),
        "keyposes": (np.float64, (4, 11)),
        "keypose_quat": (np.float64, (4, 4)),
        "keypose_joint_pos": (np.float64, (4, 7)),
        "stage": (np.int64, (n,)),
        "prev_keypose": (np.float64, (n, 11)),
        "next_keypose": (np.float64, (n, 11)),
    }
    for key, (dtype, shape) in expected.items():
        assert result[key].dtype == dtype, key
        if shape is not None:
            assert result[key].shape == shape, key
    assert isinstance(result["final_closed"], bool)
    assert result["boundaries"][0] == 0 and result["boundaries"][-1] == n
    assert result["segments"].shape[0] == result["segment_signatures"].shape[0]
    assert result["timeline"][0, 0] == 0 and result["timeline"][-1, 1] == n
    np.testing.assert_array_equal(result["timeline"][1:, 0], result["timeline"][:-1, 1])
    assert result["flags"] == []


# --------------------------------------------------------------------------------------------
# 2. Gripper timeline.
# --------------------------------------------------------------------------------------------


def widths(n: int, steps: dict, start: float = 0.08) -> np.ndarray:
    """Width series with per-frame changes ``steps[t]`` (frame t relative to t-1)."""
    delta = np.zeros(n)
    for t, d in steps.items():
        delta[t] = d
    return start + np.cumsum(delta)


def qpos(width: np.ndarray) -> np.ndarray:
    return np.stack([width / 2, -width / 2], axis=1)


def timeline_of(width, command=None, speed=None, **overrides):
    config = cfg(**overrides)
    speed = np.zeros(len(width)) if speed is None else speed
    result = oracle.gripper_timeline(qpos(width), command, speed, config)
    return result, [(iv["start"], iv["end"], iv["kind"], iv["sentinel"]) for iv in result.pop("_intervals")]


def test_frame_labels_gap_fill():
    # widths (x 0.01): 8 8 7 6 6 6 5 4 4 4 4 4 -> closing on 2, 3, 6, 7; none-run [4,6) of 2
    # frames between two closings is filled; [0,2) and [8,12) are not bounded on both sides.
    w = np.array([8, 8, 7, 6, 6, 6, 5, 4, 4, 4, 4, 4]) * 0.01
    labels = oracle.gripper_frame_labels(w, None, cfg())
    np.testing.assert_array_equal(labels, [0, 0, 1, 1, 1, 1, 1, 1, 0, 0, 0, 0])
    labels = oracle.gripper_frame_labels(w, None, cfg(fill_gap=1))
    np.testing.assert_array_equal(labels, [0, 0, 1, 1, 0, 0, 1, 1, 0, 0, 0, 0])
    # A gap of exactly fill_gap (5) frames is filled, 6 frames are not.
    for gap, filled in ((5, True), (6, False)):
        w = widths(30, {**{t: -0.002 for t in range(5, 10)}, **{t: -0.002 for t in range(10 + gap, 15 + gap)}})
        labels = oracle.gripper_frame_labels(w, None, cfg())
        assert bool(np.all(labels[10 : 10 + gap] == 1)) is filled
        assert np.all(labels[10 : 10 + gap] == (1 if filled else 0))
    # Changes of exactly the threshold are none (strict); values exact in binary.
    w2 = np.array([1.0, 0.75, 0.25, 0.5, 0.5])
    np.testing.assert_array_equal(
        oracle.gripper_frame_labels(w2, None, cfg(change_threshold=0.25, fill_gap=0)), [0, 0, 1, 0, 0]
    )


def test_command_mask_and_setpoint_mask():
    # closing on 2, 3; opening on 5, 6.
    w = np.array([8, 8, 7, 6, 6, 7, 8, 8]) * 0.01
    command = np.array([-1, -1, 1, 1, 1, 1, -1, -1.0])
    # Frame 5 opens inside the closed run -> none; frame 6 opens in the open run -> kept.
    labels = oracle.gripper_frame_labels(w, command, cfg())
    np.testing.assert_array_equal(labels, [0, 0, 1, 1, 0, 0, 2, 0])
    # Continuous set-point: frames 2, 3 close while it rises (kept); frame 5 opens while it
    # rises (masked); frame 6 opens with no set-point change (kept).
    setpoint = np.array([0, 0, 0.5, 1, 1, 1.2, 1.2, 0.5])
    labels = oracle.gripper_frame_labels(w, setpoint, cfg(mask_setpoint_frames=True))
    np.testing.assert_array_equal(labels, [0, 0, 1, 1, 0, 0, 2, 0])
    labels = oracle.gripper_frame_labels(w, setpoint, cfg())  # run mask: 5, 6 both masked
    np.testing.assert_array_equal(labels, [0, 0, 1, 1, 0, 0, 0, 0])


def test_correction_pair_dropped():
    # closing [20,25), none 25-26, opening [27,32): 27 - 20 < 30 and no moving frames.
    w = widths(60, {**{t: -0.002 for t in range(20, 25)}, **{t: 0.002 for t in range(27, 32)}})
    result, intervals = timeline_of(w)
    assert intervals == []
    assert result["final_closed"] is False
    assert result["gripper_intervals"].shape == (0, 2)


def test_correction_needs_few_moving_frames_and_short_window():
    # closing [20,25), opening [40,45): 40 - 20 = 20 < 30; moving frames in [25,40) decide.
    w = widths(80, {**{t: -0.002 for t in range(20, 25)}, **{t: 0.002 for t in range(40, 45)}})
    speed = np.zeros(80)
    speed[25:34] = 1.0  # 9 moving frames: still a correction
    assert timeline_of(w, speed=speed)[1] == []
    speed[34] = 1.0  # 10 moving frames: kept
    assert timeline_of(w, speed=speed)[1] == [(20, 25, 1, False), (40, 45, 2, False)]
    speed[25:35] = 0.05  # speed must exceed moving_speed (strict)
    assert timeline_of(w, speed=speed)[1] == []
    # opening.start - closing.start == 30 is not < 30: kept.
    w30 = widths(80, {**{t: -0.002 for t in range(20, 25)}, **{t: 0.002 for t in range(50, 55)}})
    assert timeline_of(w30)[1] == [(20, 25, 1, False), (50, 55, 2, False)]


def test_no_release_invented_after_final_closing():
    w = widths(80, {t: -0.007 for t in range(50, 60)})  # 0.08 -> 0.01
    result, intervals = timeline_of(w)
    assert intervals == [(50, 60, 1, False)]
    np.testing.assert_array_equal(result["gripper_kinds"], [1])
    np.testing.assert_array_equal(result["gripper_sentinel"], [False])
    assert result["final_closed"] is True  # width[T-1] = 0.01 < 0.02
    # Holding a can (0.044 wide): no release either; final_closed is the width test.
    result, intervals = timeline_of(widths(80, {t: -0.0036 for t in range(50, 60)}))
    assert intervals == [(50, 60, 1, False)]
    assert result["final_closed"] is False
    # No sentinel after a final opening.
    w = widths(80, {**{t: -0.004 for t in range(10, 20)}, **{t: 0.004 for t in range(50, 60)}})
    assert timeline_of(w)[1] == [(10, 20, 1, False), (50, 60, 2, False)]


def test_openings_before_first_closing_and_short_closings_dropped():
    w = widths(
        100,
        {
            **{t: 0.001 for t in range(5, 10)},  # opening [5,10): dropped
            **{t: -0.002 for t in range(20, 23)},  # closing of 3 < 4: dropped
            **{t: -0.002 for t in range(30, 40)},  # closing [30,40)
            **{t: 0.002 for t in range(60, 65)},
        },
    )  # opening [60,65)
    assert timeline_of(w)[1] == [(30, 40, 1, False), (60, 65, 2, False)]
    # keep_large_short: the 3-frame closing moves 6 mm >= 5 mm -> kept; it is then followed
    # by the closing [30,40), not by an opening, so it is no correction.
    assert timeline_of(w, keep_large_short=True)[1] == [(20, 23, 1, False), (30, 40, 1, False), (60, 65, 2, False)]
    w_small = widths(100, {**{t: -0.001 for t in range(20, 23)}, **{t: -0.002 for t in range(30, 40)}})
    assert timeline_of(w_small, keep_large_short=True)[1] == [(30, 40, 1, False)]


def test_constant_gripper_records_final_width():
    result, intervals = timeline_of(np.full(30, 0.01))
    assert intervals == [] and result["final_closed"] is True
    result, intervals = timeline_of(np.full(30, 0.044))  # a Panda holding a can
    assert intervals == [] and result["final_closed"] is False


def test_merge_hiccups():
    # closing [10,15), opening [15,17) (2 frames), closing [17,22), all touching. Without the
    # option the first two are a correction pair (no frame between them can be moving).
    w = widths(
        60,
        {
            **{t: -0.002 for t in range(10, 15)},
            **{t: 0.001 for t in range(15, 17)},
            **{t: -0.002 for t in range(17, 22)},
        },
    )
    assert timeline_of(w)[1] == [(17, 22, 1, False)]
    assert timeline_of(w, merge_hiccups=True)[1] == [(10, 22, 1, False)]
    assert timeline_of(w, merge_hiccups=True, hiccup_max_open=1)[1] == timeline_of(w)[1]


def test_merge_idle_gaps():
    # closing [10,15), slow drift back up 5e-5 per frame (below the change threshold), closing
    # [40,45). Drift over frames 15..29 = 0.75 mm <= 1 mm: merged; over 15..38 = 1.2 mm: not.
    steps = {**{t: -0.002 for t in range(10, 15)}, **{t: -0.002 for t in range(40, 45)}}
    w = widths(100, {**steps, **{t: 5e-5 for t in range(15, 30)}})
    assert timeline_of(w, merge_idle_gaps=True)[1] == [(10, 45, 1, False)]
    assert timeline_of(w)[1] == [(10, 15, 1, False), (40, 45, 1, False)]
    w_far = widths(100, {**steps, **{t: 5e-5 for t in range(15, 39)}})
    assert timeline_of(w_far, merge_idle_gaps=True)[1] == [(10, 15, 1, False), (40, 45, 1, False)]
    assert timeline_of(w, merge_idle_gaps=True, idle_gap_max=24)[1] == [
        (10, 15, 1, False),
        (40, 45, 1, False),
    ]  # gap 25 > 24


# --------------------------------------------------------------------------------------------
# 3. Correspondence rules.
# --------------------------------------------------------------------------------------------


def test_source_frame_scaling_rounding_and_clipping():
    assert oracle.source_frame(10, 101, 201) == 5  # 10 * 100 / 200
    assert oracle.source_frame(3, 101, 201) == 2  # 1.5 -> 2 (half away from zero)
    assert oracle.source_frame(5, 101, 201) == 3  # 2.5 -> 3 (not 2 as round-half-even)
    assert oracle.source_frame(7, 50, 0) == 7  # no scaling
    assert oracle.source_frame(500, 100, 0) == 99  # clipped
    assert oracle.source_frame(-4, 100, 0) == 0


def iv(start, end, kind, sentinel=False):
    return {"start": start, "end": end, "kind": kind, "sentinel": sentinel}


STILL = [(0, 100, (0, 0, 0))]


def match(workflow, intervals, n=100, timeline=STILL, moving=None, reference=0):
    moving = np.zeros(n, dtype=bool) if moving is None else moving
    return oracle.match_events(workflow, n, reference, intervals, timeline, moving)


def test_unmatched_event_keeps_source_frame():
    out = match([("grasp", 0, 40), ("grasp", 0, 160)], [iv(50, 60, 1), iv(99, 100, 2, True)], reference=199)
    # second grasp: no closing left -> its source frame round(160 * 99 / 198) = 80.
    np.testing.assert_array_equal(out["event_frames"], [50, 80])
    np.testing.assert_array_equal(out["event_source_frames"], [20, 80])
    np.testing.assert_array_equal(out["event_matched"], [True, False])
    assert out["_flags"] == ["grasp #2: no closing interval left"]


def test_strictly_increasing_fix_and_clip():
    out = match([("release", 0, 90), ("release", 0, 10)], [iv(20, 30, 1), iv(95, 98, 2)])
    np.testing.assert_array_equal(out["event_frames"], [95, 96])  # 10 pushed to 96
    out = match([("release", 0, 0), ("grasp", 0, 20), ("grasp", 0, 30)], [iv(80, 90, 1), iv(99, 100, 2, True)])
    # release 99; grasp #1 matched 80 -> pushed to 100 -> clipped 99; grasp #2 unmatched
    # (source 30) -> pushed -> clipped 99.
    np.testing.assert_array_equal(out["event_frames"], [99, 99, 99])
    np.testing.assert_array_equal(out["event_matched"], [True, True, False])
    assert sum("clipped" in f for f in out["_flags"]) == 2


def test_detach_rule():
    intervals = [iv(50, 60, 1), iv(99, 100, 2, True)]
    workflow = [("grasp", 0, 0), ("detach", 0, 0)]
    moving = np.zeros(100, dtype=bool)
    moving[70:90] = True
    np.testing.assert_array_equal(
        match(workflow, intervals, moving=moving)["event_frames"], [50, 70]
    )  # max(e = 60, first moving 70)
    moving[60] = True  # closing ends while moving
    np.testing.assert_array_equal(match(workflow, intervals, moving=moving)["event_frames"], [50, 60])
    moving[:] = False
    moving[55] = True  # first moving before e: max -> e
    np.testing.assert_array_equal(match(workflow, intervals, moving=moving)["event_frames"], [50, 60])
    np.testing.assert_array_equal(match(workflow, intervals)["event_frames"], [50, 60])
    # closing.end == T is clipped to T-1.
    out = match([("grasp", 0, 0), ("detach", 0, 0)], [iv(90, 100, 1), iv(99, 100, 2, True)])
    np.testing.assert_array_equal(out["event_frames"], [90, 99])
    # No matched grasp before it: unmatched.
    out = match([("detach", 0, 33)], intervals)
    assert not out["event_matched"][0] and out["event_frames"][0] == 33


def test_interact_rule():
    timeline = [
        (0, 20, (0, 0, 0)),
        (20, 40, (1, 0, 0)),
        (40, 60, (0, 0, 0)),
        (60, 80, (0, -2, 0)),
        (80, 100, (0, 0, 0)),
    ]
    moving = np.zeros(100, dtype=bool)
    moving[20:40] = moving[60:80] = True

    def interact_frame(release_start):
        intervals = [iv(5, 10, 1), iv(release_start, release_start + 3, 2)]
        out = match(
            [("grasp", 0, 0), ("interact", 0, 50), ("release", 0, 0)], intervals, timeline=timeline, moving=moving
        )
        return int(out["event_frames"][1]), bool(out["event_matched"][1])

    assert interact_frame(85) == (60, True)  # stable interval -> last moving before it
    assert interact_frame(65) == (60, True)  # moving interval -> its start
    assert interact_frame(45) == (20, True)
    assert interact_frame(12) == (50, False)  # stable, no moving interval before: unmatched
    # No release after it in the workflow: unmatched.
    out = match(
        [("grasp", 0, 0), ("interact", 0, 42)], [iv(5, 10, 1), iv(99, 100, 2, True)], timeline=timeline, moving=moving
    )
    assert out["event_frames"][1] == 42 and not out["event_matched"][1]


def test_land_rule_clips_to_subtask_end():
    workflow = [("grasp", 0, 0), ("release", 0, 0), ("land", 0, 0), ("grasp", 1, 0), ("release", 1, 0), ("land", 1, 0)]
    intervals = [iv(10, 20, 1), iv(40, 48, 2), iv(60, 70, 1), iv(90, 95, 2)]
    np.testing.assert_array_equal(match(workflow, intervals)["event_frames"], [10, 40, 48, 60, 90, 95])
    # Opening reaching past the next subtask's grasp: land = 60 - 1.
    intervals = [iv(10, 20, 1), iv(40, 65, 2), iv(60, 70, 1), iv(90, 100, 2)]
    np.testing.assert_array_equal(match(workflow, intervals)["event_frames"], [10, 40, 59, 60, 90, 99])
    # The sentinel's end is T, clipped to T-1 as the last subtask's end.
    out = match([("grasp", 0, 0), ("release", 0, 0), ("land", 0, 0)], [iv(10, 20, 1), iv(99, 100, 2, True)])
    np.testing.assert_array_equal(out["event_frames"], [10, 99, 99])  # pushed then clipped


def test_auto_mode_events_in_time_order():
    intervals = [iv(10, 20, 1), iv(40, 48, 2), iv(60, 70, 1), iv(99, 100, 2, True)]
    out = match(None, intervals)
    np.testing.assert_array_equal(out["event_types"], [0, 1, 0, 1])
    np.testing.assert_array_equal(out["event_frames"], [10, 40, 60, 99])
    assert out["event_matched"].all()


def test_empty_workflow_is_an_error():
    with pytest.raises(ValueError):
        match([], [iv(10, 20, 1)])


# --------------------------------------------------------------------------------------------
# 4. Keyposes, rotations, normalisation.
# --------------------------------------------------------------------------------------------


def test_stage_prev_next():
    n = 10
    pos = np.arange(n * 3, dtype=float).reshape(n, 3)
    demo = {
        "eef_pos": pos,
        "eef_quat": np.tile([0, 0, 0, 1.0], (n, 1)),
        "gripper_qpos": np.zeros((n, 2)),
        "joint_pos": np.arange(n * 2.0).reshape(n, 2),
    }
    out = oracle.extract_keyposes(demo, np.array([3, 7]))
    np.testing.assert_array_equal(out["stage"], [0, 0, 0, 1, 1, 1, 1, 1, 1, 1])
    np.testing.assert_array_equal(out["keyposes"][:, :3], pos[[3, 7]])
    np.testing.assert_array_equal(out["keypose_joint_pos"], [[6, 7], [14, 15]])
    np.testing.assert_array_equal(out["next_keypose"][:3, :3], np.tile(pos[3], (3, 1)))
    np.testing.assert_array_equal(out["next_keypose"][3:, :3], np.tile(pos[7], (7, 1)))
    np.testing.assert_array_equal(out["prev_keypose"][:3, :3], np.tile(pos[0], (3, 1)))
    np.testing.assert_array_equal(out["prev_keypose"][3:, :3], np.tile(pos[3], (7, 1)))
    np.testing.assert_allclose(out["keyposes"][0, 3:9], [1, 0, 0, 0, 1, 0])


def test_r6d_known_rotations_and_round_trip():
    s = np.sqrt(0.5)
    np.testing.assert_allclose(oracle.oracle_quat_to_r6d([0, 0, 0, 1.0]), [1, 0, 0, 0, 1, 0])
    # 90 degrees about z: R = [[0,-1,0],[1,0,0],[0,0,1]] -> columns (0,1,0), (-1,0,0).
    np.testing.assert_allclose(oracle.oracle_quat_to_r6d([0, 0, s, s]), [0, 1, 0, -1, 0, 0], atol=1e-15)
    # 180 degrees about x: R = diag(1, -1, -1).
    np.testing.assert_allclose(oracle.oracle_quat_to_r6d([1.0, 0, 0, 0]), [1, 0, 0, 0, -1, 0], atol=1e-15)
    np.testing.assert_allclose(oracle.oracle_r6d_to_quat([1, 0, 0, 0, -1, 0]), [1, 0, 0, 0], atol=1e-15)
    # Gram-Schmidt on a scaled, skewed input.
    np.testing.assert_allclose(oracle.oracle_r6d_to_quat([2, 0, 0, 1, 1, 0]), [0, 0, 0, 1], atol=1e-15)
    rng = np.random.default_rng(7)
    q = rng.normal(size=(200, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    back = oracle.oracle_r6d_to_quat(oracle.oracle_quat_to_r6d(q))
    assert (back[:, 3] >= 0).all()
    np.testing.assert_allclose(back, q * np.sign(q[:, 3:4]), atol=1e-12)


def test_normalisation_with_small_range_guard():
    a = np.zeros((1, 11))
    b = np.zeros((2, 11))
    a[0, 0], b[:, 0] = 0.0, [2.0, 1.0]
    a[:, 1] = b[:, 1] = 1.0  # constant channel
    lo, hi = oracle.oracle_normalise([a, np.zeros((0, 11)), b])
    assert lo[0] == 0 and hi[0] == 2 and lo[1] == hi[1] == 1
    x = np.zeros(11)
    x[0], x[1] = 1.5, 1.25
    xn = oracle.oracle_apply_norm(x, lo, hi)
    assert xn[0] == pytest.approx(0.5) and xn[1] == pytest.approx(0.25)
    np.testing.assert_allclose(oracle.oracle_unapply_norm(xn, lo, hi), x)
    np.testing.assert_allclose(oracle.oracle_apply_norm(b, lo, hi)[:, 0], [1.0, 0.0])
    with pytest.raises(ValueError):
        oracle.oracle_normalise([np.zeros((0, 11))])


def test_bad_demos_are_flagged():
    demo = _still_demo(np.zeros((20, 3)))
    demo["gripper_qpos"][7, 1] = np.nan
    assert oracle.oracle_label_demo(demo, cfg(), None) == {"flags": ["gripper_qpos: non-finite value at frame 7"]}
    demo = _still_demo(np.zeros((20, 3)))
    demo["gripper_command"] = np.zeros(20)
    demo["gripper_command"][3] = np.inf
    assert oracle.oracle_label_demo(demo, cfg(), None)["flags"] == ["gripper_command: non-finite value at frame 3"]
    assert oracle.oracle_label_demo(_still_demo(np.zeros((0, 3))), cfg(), None) == {
        "flags": ["eef_pos: empty demo (T == 0)"]
    }


# --------------------------------------------------------------------------------------------
# Synthetic demos with known answers.
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("preset_name", ["can", "square"])
@pytest.mark.parametrize("kind", ["pick_place", "hesitant", "correction"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_oracle_finds_ground_truth_on_synthetic(preset_name, kind, seed):
    demo = synthetic.make_synthetic_demo(np.random.default_rng(seed), kind=kind)
    n = len(demo["eef_pos"])
    result = oracle.oracle_label_demo(demo, cfg(preset_name), synthetic.synthetic_workflow(demo), reference_length=n)
    assert result["flags"] == []
    grasp, detach, release, land = (int(f) for f in result["event_frames"])
    assert grasp == demo["gt_grasp"][0]
    assert release == demo["gt_release"][0]
    assert land == demo["gt_land"][0]
    closing_end = int(result["gripper_intervals"][0, 1])
    # Detach at the lift onset: the min-jerk lift passes 0.015 m/s within a few frames.
    assert closing_end <= detach and 0 <= detach - demo["gt_detach"][0] <= 4
    # Exactly one closing and one opening survive (a correction pair is dropped).
    np.testing.assert_array_equal(result["gripper_kinds"], [1, 2])
    assert not result["gripper_sentinel"].any()
    np.testing.assert_array_equal(result["stage"][:grasp], 0)
    assert result["stage"][grasp] == 1  # the first keypose with f_k > t
    assert result["stage"][-1] == 3


def test_regrasp_both_closings_found_and_ordinal_takes_the_missed_one():
    demo = synthetic.make_synthetic_demo(np.random.default_rng(4), kind="regrasp")
    auto = oracle.oracle_label_demo(demo, cfg("can"), None)
    closings = auto["gripper_intervals"][auto["gripper_kinds"] == 1][:, 0]
    np.testing.assert_array_equal(closings, [demo["gt_missed_grasp"][0], demo["gt_grasp"][0]])
    assert demo["gt_release"][0] in auto["event_frames"][auto["event_types"] == 1]
    # The authors' ordinal matching takes the first closing: the known weakness on re-grasps.
    ordinal = oracle.oracle_label_demo(
        demo, cfg("can", matching="ordinal"), synthetic.synthetic_workflow(demo), reference_length=len(demo["eef_pos"])
    )
    assert ordinal["event_frames"][0] == demo["gt_missed_grasp"][0]
    # The time-aware alignment (section 3a) skips the missed cycle and notes it.
    aligned = oracle.oracle_label_demo(
        demo, cfg("can", matching="aligned"), synthetic.synthetic_workflow(demo), reference_length=len(demo["eef_pos"])
    )
    assert aligned["event_frames"][0] == demo["gt_grasp"][0]
    assert aligned["flags"] == []
    assert aligned["notes"][0].endswith("skipped (closed on nothing)")


def test_hold_end_has_no_release():
    """A demo that ends holding the object (like the human Lift recording) released nothing:
    the grasp is its only gripper event."""
    demo = synthetic.make_synthetic_demo(np.random.default_rng(5), kind="hold_end")
    result = oracle.oracle_label_demo(demo, cfg("square"), None)
    np.testing.assert_array_equal(result["event_frames"], [demo["gt_grasp"][0]])
    np.testing.assert_array_equal(result["gripper_sentinel"], [False])
    # Holding a can: the command is closed at the end (the width alone, ~0.042 m, says open).
    assert result["final_closed"] is True


def test_synthetic_demo_contents():
    demo = synthetic.make_synthetic_demo(np.random.default_rng(3), kind="correction", n_frames=240)
    n = 240
    assert demo["eef_pos"].shape == (n, 3) and demo["actions"].shape == (n, 7)
    assert demo["object"].shape == (n, 14) and demo["robot0_joint_pos"].shape == (n, 7)
    for key in ("eef_quat", "robot0_eef_quat_site"):
        np.testing.assert_allclose(np.linalg.norm(demo[key], axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(demo["gripper_qpos"][:, 0], -demo["gripper_qpos"][:, 1], atol=1e-4)
    assert set(np.unique(demo["gripper_command"])) == {-1.0, 1.0}
    np.testing.assert_array_equal(demo["actions"][:, -1], demo["gripper_command"])
    # Grasp and release are the frames whose command switched; the fingers move a frame later.
    g, r = int(demo["gt_grasp"][0]), int(demo["gt_release"][0])
    assert demo["gripper_command"][g - 1] == -1 and demo["gripper_command"][g] == 1
    assert demo["gripper_command"][r - 1] == 1 and demo["gripper_command"][r] == -1
    width = demo["gripper_qpos"][:, 0] - demo["gripper_qpos"][:, 1]
    assert width[g + 1] < width[g] - 5e-4 and width[r + 1] > width[r] + 5e-4
    assert demo["gt_corrections"].shape == (1, 2)
    # Open ~0.08 wide, ~0.042 while holding.
    assert demo["gripper_qpos"][0, 0] == pytest.approx(0.04, abs=1e-4)
    assert demo["gripper_qpos"][(g + r) // 2, 0] == pytest.approx(0.021, abs=1e-4)
    # The object rests until grasped, then rides with the grip site (fixed relative pose,
    # exact without position noise) until released, then rests again.
    quiet = synthetic.make_synthetic_demo(np.random.default_rng(3), kind="correction", n_frames=240, noise=0.0)
    g, r = int(quiet["gt_grasp"][0]), int(quiet["gt_release"][0])
    obj = quiet["object"]
    np.testing.assert_allclose(np.ptp(obj[:g, 7:10], axis=0), 0.0, atol=1e-12)
    held = slice(int(quiet["gt_detach"][0]), r)
    np.testing.assert_allclose(np.ptp(obj[held, 0:7], axis=0), 0.0, atol=1e-9)
    assert np.ptp(obj[held, 9]) > 0.05  # lifted and lowered
    np.testing.assert_allclose(np.ptp(obj[r:, 7:10], axis=0), 0.0, atol=1e-12)
    # Phases tile the demo.
    phases = demo["gt_phases"]
    assert phases[0, 0] == 0 and phases[-1, 1] == n
    np.testing.assert_array_equal(phases[1:, 0], phases[:-1, 1])


def test_synthetic_determinism():
    a = synthetic.make_synthetic_demo(np.random.default_rng(11), kind="hesitant")
    b = synthetic.make_synthetic_demo(np.random.default_rng(11), kind="hesitant")
    c = synthetic.make_synthetic_demo(np.random.default_rng(12), kind="hesitant")
    for key, value in a.items():
        if isinstance(value, np.ndarray):
            np.testing.assert_array_equal(value, b[key])
    assert not np.array_equal(a["eef_pos"][:10], c["eef_pos"][:10])


def test_write_synthetic_dataset(tmp_path):
    h5py = pytest.importorskip("h5py")
    path = synthetic.write_synthetic_dataset(tmp_path / "syn.hdf5", n_demos=3, seed=1)
    again = synthetic.write_synthetic_dataset(tmp_path / "again.hdf5", n_demos=3, seed=1)
    assert path.read_bytes() == again.read_bytes()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["again.hdf5", "syn.hdf5"]
    with h5py.File(path, "r") as f:
        data = f["data"]
        assert sorted(data.keys()) == ["demo_0", "demo_1", "demo_2"]
        total = 0
        for name in data:
            g = data[name]
            n = int(g.attrs["num_samples"])
            total += n
            assert sorted(g["obs"].keys()) == sorted(synthetic.DEMO_FIELD_OF_KEY)
            for key in ("actions", "states", "rewards", "dones"):
                assert g[key].shape[0] == n
            assert g["obs/robot0_eef_pos"].shape == (n, 3)
            assert "<mujoco" in g.attrs["model_file"]
            for key in ("gt_grasp", "gt_detach", "gt_release", "gt_land"):
                assert g.attrs[key].dtype.kind == "i"
        assert int(data.attrs["total"]) == total
        import json

        assert json.loads(data.attrs["env_args"])["env_name"] == "Synthetic"
        assert list(f["mask/train"][()]) == [b"demo_0", b"demo_1"]
        assert list(f["mask/valid"][()]) == [b"demo_2"]
        # The stored demo is the one make_synthetic_demo returns for the spawned generator.
        child = np.random.SeedSequence(1).spawn(3)[1]
        demo = synthetic.make_synthetic_demo(np.random.default_rng(child), kind="hesitant")
        np.testing.assert_array_equal(data["demo_1/obs/robot0_eef_pos"][()], demo["eef_pos"])
        np.testing.assert_array_equal(data["demo_1"].attrs["gt_grasp"], demo["gt_grasp"])


def test_write_synthetic_dataset_failure_leaves_existing_file(tmp_path):
    path = synthetic.write_synthetic_dataset(tmp_path / "syn.hdf5", n_demos=1, seed=0)
    before = path.read_bytes()
    with pytest.raises(Exception):
        synthetic.write_synthetic_dataset(path, n_demos=2, seed=5, noise="not a number")
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["syn.hdf5"]
