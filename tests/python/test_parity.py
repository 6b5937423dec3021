"""The C++ labeller's own rules (``rules="keypose"``) against the independent numpy/scipy oracle
(tests/python/oracle.py, written from docs/labelling.md, not from the C++), interval for interval
and frame for frame, on synthetic demos, random walks and hand-made edge cases. The reference
mode is checked against the authors' program itself in test_authors_parity.py."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.signal import savgol_filter

import keypose
import oracle
from keypose import _core
from keypose.sim.synthetic import KINDS, make_synthetic_demo
from keypose.workflow import shipped_workflow

EXACT_KEYS = (
    "axis_labels",
    "boundaries",
    "segments",
    "segment_signatures",
    "phases",
    "phase_signatures",
    "timeline",
    "timeline_signatures",
    "timeline_phase",
    "moving",
    "gripper_frame_labels",
    "gripper_intervals",
    "gripper_kinds",
    "gripper_sentinel",
    "event_types",
    "event_frames",
    "event_source_frames",
    "event_matched",
    "stage",
)
CLOSE_KEYS = (
    "smoothed",
    "gripper_width",
    "keyposes",
    "keypose_quat",
    "keypose_joint_pos",
    "prev_keypose",
    "next_keypose",
)
# Differences of smoothed positions: rounding of about 1e-16 m is divided by the 0.04 s interval
# and cancels, so these are compared with an absolute tolerance.
VELOCITY_KEYS = ("velocity", "averaged_velocity", "onset_speed")


def assert_same_labels(cpp: dict, ref: dict, where: str) -> None:
    for key in EXACT_KEYS:
        a, b = np.asarray(cpp[key]), np.asarray(ref[key])
        assert a.shape == b.shape, f"{where}: {key} shape {a.shape} != oracle {b.shape}"
        assert np.array_equal(a, b), f"{where}: {key} differs\nC++    {a}\noracle {b}"
    for key in CLOSE_KEYS:
        a, b = np.asarray(cpp[key], dtype=float), np.asarray(ref[key], dtype=float)
        assert a.shape == b.shape, f"{where}: {key} shape {a.shape} != oracle {b.shape}"
        np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-12, err_msg=f"{where}: {key}")
    for key in VELOCITY_KEYS:
        np.testing.assert_allclose(cpp[key], ref[key], rtol=1e-10, atol=1e-9, err_msg=f"{where}: {key}")
    assert bool(cpp["final_closed"]) == bool(ref["final_closed"]), where


def label_both(demo: dict, config: keypose.LabelConfig, workflow) -> tuple[dict, dict]:
    """Both labellers on one demo; workflow None is auto mode."""
    result = keypose.label_arrays([demo], config=config, workflow="auto" if workflow is None else workflow)
    labels = result.demos[0]
    events = [(e.primitive, e.subtask, e.frame) for e in workflow.events] if workflow is not None else None
    ref = oracle.oracle_label_demo(
        demo, config.to_dict(), events, workflow.reference_length if workflow is not None else 0
    )
    return labels, ref


def synthetic_demos(count: int, seed: int):
    rng = np.random.default_rng(seed)
    for i in range(count):
        kind = KINDS[i % len(KINDS)]
        yield f"{kind}#{i}", make_synthetic_demo(rng, kind=kind)


@pytest.mark.parametrize("window", [3, 5, 21, 41, 61, 81])
def test_savgol_matches_scipy_interp(window):
    rng = np.random.default_rng(window)
    for n in (window, window + 1, 2 * window + 7, 300):
        x = np.cumsum(rng.normal(size=n)) + 5.0
        expected = savgol_filter(x, window, 2, mode="interp")
        got = _core.savgol_filter(x, window, 2)
        np.testing.assert_allclose(got, expected, rtol=1e-10, atol=0)


@pytest.mark.parametrize("matching", ["aligned", "ordinal"])
@pytest.mark.parametrize("task", ["square", "can", "custom"])
def test_synthetic_demos_match_oracle(task, matching):
    config = keypose.preset(task, matching=matching)
    workflow = shipped_workflow("can" if task == "can" else "square")
    for where, demo in synthetic_demos(10, seed={"square": 1, "can": 2, "custom": 3}[task]):
        labels, ref = label_both(demo, config, workflow)
        assert labels.problems == [] or ref["flags"], where
        assert_same_labels(labels.arrays, ref, f"{task} {where}")
        assert len(labels.problems) == len(ref["flags"]), (where, labels.problems, ref["flags"])


@pytest.mark.parametrize("task", ["square", "can"])
def test_object_aware_rules_match_oracle(task):
    """With the object's position (robosuite 1.5 layout: columns 7-9 of ``object``), detach,
    land and (square, with its goal height) interact follow the object."""
    config = keypose.preset(task)
    workflow = shipped_workflow(task)
    followed = 0
    for where, demo in synthetic_demos(10, seed={"square": 9, "can": 10}[task]):
        demo = {
            **demo,
            "object_pos": np.ascontiguousarray(demo["object"][:, 7:10]),
            "object_quat": np.ascontiguousarray(demo["object"][:, 10:14]),
        }
        labels, ref = label_both(demo, config, workflow)
        assert_same_labels(labels.arrays, ref, f"object {task} {where}")
        hand_only, _ = label_both({**demo, "object_pos": None, "object_quat": None}, config, workflow)
        followed += [e.frame for e in labels.events] != [e.frame for e in hand_only.events]
    assert followed >= 5, "the object-aware rules changed almost no event"


def test_auto_mode_matches_oracle():
    config = keypose.preset("square")
    for where, demo in synthetic_demos(10, seed=4):
        labels, ref = label_both(demo, config, None)
        assert_same_labels(labels.arrays, ref, f"auto {where}")


@pytest.mark.parametrize(
    "overrides",
    [
        {"snap_to_command": False},
        {"matching": "ordinal", "snap_to_command": False, "detach_at_onset": False},
        {"object_events": False, "interact_at_slow_alignment": True},
    ],
    ids=["no snap", "ordinal, no snap, phase detach", "slow-alignment interact"],
)
def test_without_command_snap_matches_oracle(overrides):
    config = keypose.preset("square", **overrides)
    workflow = shipped_workflow("square")
    rng = np.random.default_rng(8)
    demos = [demo for _, demo in synthetic_demos(10, seed=7)]
    demos += [random_walk_demo(rng, int(rng.integers(1, 420))) for _ in range(10)]
    for i, demo in enumerate(demos):
        for wf in (workflow, None):
            labels, ref = label_both(demo, config, wf)
            assert_same_labels(labels.arrays, ref, f"no command snap {i}")


def test_real_robot_options_match_oracle():
    config = keypose.preset(
        "square", merge_hiccups=True, merge_idle_gaps=True, keep_large_short=True, mask_setpoint_frames=True
    )
    workflow = shipped_workflow("square")
    for where, demo in synthetic_demos(10, seed=5):
        labels, ref = label_both(demo, config, workflow)
        assert_same_labels(labels.arrays, ref, f"options {where}")


def random_walk_demo(rng: np.random.Generator, n: int) -> dict:
    """Random moves and pauses with random gripper activity: no structure to lean on."""
    steps = rng.normal(scale=0.004, size=(n, 3)) * (rng.random((n, 1)) < 0.7)
    drift = np.repeat(rng.normal(scale=0.004, size=(n // 40 + 1, 3)), 40, axis=0)[:n]
    pos = np.cumsum(steps + drift, axis=0) + np.array([0.0, 0.0, 0.9])
    quat = np.tile([1.0, 0.0, 0.0, 0.0], (n, 1)) + rng.normal(scale=0.01, size=(n, 4))
    width = 0.08 - np.clip(np.cumsum(rng.choice([-1, 0, 0, 0, 1], size=n)) * 0.004, 0.0, 0.06)
    command = np.where(np.diff(width, prepend=width[0]) < 0, 1.0, -1.0)
    return {
        "eef_pos": pos,
        "eef_quat": quat,
        "gripper_qpos": np.stack([width / 2, -width / 2], axis=1),
        "gripper_command": command,
        "joint_pos": rng.normal(size=(n, 7)),
    }


def test_random_walks_match_oracle():
    rng = np.random.default_rng(6)
    config = keypose.preset("square")
    workflow = shipped_workflow("square")
    for trial in range(25):
        n = int(rng.integers(1, 420))
        demo = random_walk_demo(rng, n)
        for wf in (workflow, None):
            labels, ref = label_both(demo, config, wf)
            assert_same_labels(labels.arrays, ref, f"random walk {trial} (T={n})")


@pytest.mark.parametrize("n", [1, 2, 3, 10, 30, 40, 41])
def test_short_demos_match_oracle(n):
    rng = np.random.default_rng(n)
    demo = random_walk_demo(rng, n)
    labels, ref = label_both(demo, keypose.preset("square"), shipped_workflow("square"))
    assert_same_labels(labels.arrays, ref, f"short demo T={n}")


def test_constant_demo_is_flagged_and_matches_oracle():
    n = 150
    demo = {
        "eef_pos": np.full((n, 3), 0.5),
        "eef_quat": np.tile([0, 0, 0, 1.0], (n, 1)),
        "gripper_qpos": np.tile([0.022, -0.022], (n, 1)),
    }
    labels, ref = label_both(demo, keypose.preset("can"), shipped_workflow("can"))
    assert_same_labels(labels.arrays, ref, "constant demo")
    assert not labels.ok
    assert not any(e.matched for e in labels.events)
    assert any("gripper never opens or closes" in p for p in labels.problems)
