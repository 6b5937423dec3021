"""The time-aware alignment (docs/labelling.md, section 3a): the C++ dynamic programme against the
oracle's exhaustive search, and what it does on retries, re-grips and surplus events that the
authors' ordinal matching gets wrong."""

from __future__ import annotations

import numpy as np
import pytest
from test_parity import assert_same_labels, random_walk_demo

import keypose
import oracle
from keypose.sim.synthetic import KINDS, make_synthetic_demo, synthetic_workflow
from keypose.workflow import Workflow, shipped_workflow

ALIGN_WORDS = ("fits it", "where the workflow expects")


def workflow_of(events: list[tuple[str, int, int]], reference_length: int) -> Workflow:
    """A Workflow from (primitive, subtask, frame) triples."""
    document: dict = {"meta": {"reference_length": reference_length}}
    for primitive, subtask, frame in events:
        body = document.setdefault(f"subtask{subtask + 1}", {"interaction": {"connections": []}})
        body["interaction"]["connections"].append([["robot", "object"], primitive, frame])
    return Workflow.from_document(document)


def label_both(demo: dict, config: keypose.LabelConfig, workflow: Workflow):
    labels = keypose.label_arrays([demo], config=config, workflow=workflow).demos[0]
    ref = oracle.oracle_label_demo(
        demo, config.to_dict(), [(e.primitive, e.subtask, e.frame) for e in workflow.events], workflow.reference_length
    )
    return labels, ref


def assert_same_alignment(labels, ref: dict, where: str) -> None:
    assert_same_labels(labels.arrays, ref, where)
    assert labels.notes == ref["notes"], where
    mine = [p for p in labels.problems if any(w in p for w in ALIGN_WORDS)]
    theirs = [p for p in ref["flags"] if any(w in p for w in ALIGN_WORDS)]
    assert mine == theirs, where
    assert len(labels.problems) == len(ref["flags"]), (where, labels.problems, ref["flags"])


def two_cycles(demo_a: dict, demo_b: dict) -> dict:
    """Two synthetic demos played one after the other: a task with two pick-and-places."""
    keys = ("eef_pos", "eef_quat", "gripper_qpos", "gripper_command", "joint_pos")
    joined = {k: np.concatenate([demo_a[k], demo_b[k]]) for k in keys}
    joined["eef_pos"][len(demo_a["eef_pos"]) :] += demo_a["eef_pos"][-1] - demo_b["eef_pos"][0]
    return joined


@pytest.mark.parametrize("task", ["square", "can"])
def test_aligned_matches_oracle_on_synthetic(task):
    config = keypose.preset(task, matching="aligned")
    rng = np.random.default_rng({"square": 11, "can": 12}[task])
    shipped = shipped_workflow(task)
    for i in range(10):
        kind = KINDS[i % len(KINDS)]
        demo = make_synthetic_demo(rng, kind=kind)
        for workflow in (shipped, workflow_of(synthetic_workflow(demo), len(demo["eef_pos"]))):
            labels, ref = label_both(demo, config, workflow)
            assert_same_alignment(labels, ref, f"{task} {kind}#{i}")


def test_aligned_matches_oracle_on_two_pick_and_places():
    config = keypose.preset("square")
    rng = np.random.default_rng(13)
    for trial in range(6):
        a = make_synthetic_demo(rng, kind=KINDS[trial % len(KINDS)])
        b = make_synthetic_demo(rng, kind=KINDS[(trial + 3) % len(KINDS)])
        demo = two_cycles(a, b)
        # The workflow read on a clean reference: each half's events, the second shifted.
        events = [
            (p, s, f)
            for p, s, f in synthetic_workflow(make_synthetic_demo(np.random.default_rng(trial), kind="pick_place"))
        ]
        n_ref = 300
        second = [(p, s + 2, f + n_ref) for p, s, f in events]
        workflow = workflow_of(events + second, 2 * n_ref + 50)
        labels, ref = label_both(demo, config, workflow)
        assert_same_alignment(labels, ref, f"two cycles #{trial}")


def test_aligned_matches_oracle_on_random_walks():
    rng = np.random.default_rng(14)
    config = keypose.preset("square")
    workflows = [
        shipped_workflow("square"),
        workflow_of(
            [
                ("grasp", 0, 30),
                ("release", 0, 90),
                ("grasp", 1, 150),
                ("detach", 1, 160),
                ("release", 1, 250),
                ("land", 1, 260),
            ],
            300,
        ),
    ]
    for trial in range(20):
        n = int(rng.integers(1, 320))
        demo = random_walk_demo(rng, n)
        for workflow in workflows:
            labels, ref = label_both(demo, config, workflow)
            assert_same_alignment(labels, ref, f"random walk {trial} (T={n})")


def test_parameters_reach_both_the_core_and_the_oracle():
    """Changing each parameter changes the answer of some demo, identically in both."""
    rng = np.random.default_rng(15)
    demos = [make_synthetic_demo(rng, kind="regrasp") for _ in range(3)]
    demos += [random_walk_demo(rng, 300) for _ in range(3)]
    workflow = shipped_workflow("square")
    overrides = [
        dict(align_empty_cost=0.0),
        dict(align_anchor_weight=2.0),
        dict(align_time_constant=1.0),
        dict(align_skip_cost=2.0),
        dict(align_miss_cost=0.1),
        dict(align_max_stretch=1.05),
        dict(align_empty_width=0.05),
    ]
    for override in overrides:
        config = keypose.preset("square", **override)
        for i, demo in enumerate(demos):
            labels, ref = label_both(demo, config, workflow)
            assert_same_alignment(labels, ref, f"{override} demo {i}")


def test_ordinal_matches_oracle_on_random_walks():
    rng = np.random.default_rng(16)
    config = keypose.preset("square", matching="ordinal")
    for trial in range(15):
        demo = random_walk_demo(rng, int(rng.integers(1, 420)))
        labels, ref = label_both(demo, config, shipped_workflow("square"))
        assert_same_labels(labels.arrays, ref, f"ordinal random walk {trial}")
        assert labels.notes == [] and ref["notes"] == []


def test_regrasp_aligned_finds_the_real_grasp_ordinal_the_missed_one():
    rng = np.random.default_rng(17)
    for trial in range(8):
        demo = make_synthetic_demo(rng, kind="regrasp")
        workflow = shipped_workflow("square")
        aligned = keypose.label_arrays([demo], workflow=workflow).demos[0]
        ordinal = keypose.label_arrays(
            [demo], workflow=workflow, config=keypose.preset("square", matching="ordinal")
        ).demos[0]
        frames = {e.primitive: e.frame for e in aligned.events}
        assert frames["grasp"] == demo["gt_grasp"][0], trial
        assert frames["release"] == demo["gt_release"][0], trial
        assert aligned.ok, aligned.problems
        assert aligned.notes[0].startswith(f"extra closing [{demo['gt_missed_grasp'][0]}, ")
        assert aligned.notes[0].endswith("(closed on nothing)")
        assert ordinal.events[0].frame == demo["gt_missed_grasp"][0]


def test_regrasp_without_the_empty_cue_timing_alone_decides():
    rng = np.random.default_rng(18)
    config = keypose.preset("square", align_empty_cost=0.0)
    hits = 0
    for trial in range(8):
        demo = make_synthetic_demo(rng, kind="regrasp")
        labels = keypose.label_arrays([demo], config=config).demos[0]
        hits += labels.events[0].frame == demo["gt_grasp"][0]
    assert hits >= 7


def test_brief_regrip_while_holding_is_skipped():
    """A hiccup in the middle of the carry (open a little, close again) is an extra opening and
    closing; ordinal matching releases at the hiccup, the alignment at the real release."""
    rng = np.random.default_rng(19)
    demo = make_synthetic_demo(rng, kind="pick_place")
    grasp, release = int(demo["gt_grasp"][0]), int(demo["gt_release"][0])
    mid = (grasp + release) // 2
    qpos = demo["gripper_qpos"].copy()
    bump = np.zeros(len(qpos))
    bump[mid : mid + 6] = np.linspace(0.0, 0.006, 6)
    bump[mid + 6 : mid + 12] = np.linspace(0.006, 0.0, 6)
    qpos[:, 0] += bump
    qpos[:, 1] -= bump
    demo["gripper_qpos"] = qpos
    demo["gripper_command"] = None  # the command never changed; no mask and no snap
    aligned = keypose.label_arrays([demo]).demos[0]
    ordinal = keypose.label_arrays([demo], config=keypose.preset("square", matching="ordinal")).demos[0]
    # Without a command the release is the first finger motion, a frame after the command.
    assert {e.primitive: e.frame for e in aligned.events}["release"] == release + 1
    assert {e.primitive: e.frame for e in ordinal.events}["release"] < release
    assert len(aligned.notes) == 2 and aligned.ok


def test_timing_conflict_is_flagged_and_summarised():
    rng = np.random.default_rng(20)
    demo = make_synthetic_demo(rng, kind="pick_place")
    n = len(demo["eef_pos"])
    grasp = int(demo["gt_grasp"][0])
    # A workflow that says the object is held for a tenth of the time this demo holds it.
    held = int(demo["gt_release"][0]) - grasp
    workflow = workflow_of([("grasp", 0, grasp), ("release", 0, grasp + held // 10)], n)
    result = keypose.label_arrays([demo], workflow=workflow)
    labels = result.demos[0]
    assert not labels.ok
    assert labels.problems == [
        f"release #1: {held} frames after grasp #1 where the workflow expects about {held // 10}"
    ]
    assert "flagged demo_0: release #1:" in result.summary()


def test_notes_reach_the_summary_and_the_label_file(tmp_path):
    rng = np.random.default_rng(21)
    demos = [make_synthetic_demo(rng, kind=k) for k in ("pick_place", "regrasp")]
    result = keypose.label_arrays(demos)
    assert result.demos[0].notes == []
    summary = result.summary()
    assert "note demo_1: extra closing" in summary
    assert "2 ok, 0 flagged" in summary
    path = keypose.write_labels(result, tmp_path / "labels.hdf5")
    stored = keypose.read_labels(path)
    assert stored["demos"]["demo_1"]["notes"] == result.demos[1].notes
    assert stored["config"]["matching"] == "aligned"


@pytest.mark.parametrize("value", ["dtw", "", 3])
def test_bad_matching_mode_is_a_clear_error(value):
    with pytest.raises(keypose.ConfigError, match="matching must be one of ordinal, aligned"):
        keypose.preset("square", matching=value)


def test_bad_alignment_parameters_are_clear_errors():
    with pytest.raises(keypose.ConfigError, match="align_time_constant must be > 0"):
        keypose.preset("square", align_time_constant=0)
    with pytest.raises(keypose.ConfigError, match="align_max_stretch must be >= 1"):
        keypose.preset("square", align_max_stretch=0.5)
    with pytest.raises(keypose.ConfigError, match="align_miss_cost must be >= 0"):
        keypose.preset("square", align_miss_cost=-1)
