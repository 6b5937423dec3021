"""Reference mode against the authors' labeller itself: the fixtures in
``tests/fixtures/authors_labeller`` are the output of their unchanged code
(CQU-finnalweapon/Keyframe_detection) on three files, in auto and VL mode, for the can and square
presets. Every demo must give the same movement and gripper intervals, the same events and the
same keypose frames. The comparison is with the authors' program, not with a reading of it."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

import keypose
from keypose.config import AUTHORS_REFERENCE
from keypose.workflow import ALIASES, Workflow

FIXTURES = Path(__file__).resolve().parents[1] / "fixtures" / "authors_labeller"
#: (input file, fixture stem, VL answers folder or None for auto mode)
CASES = [
    ("synth_s11.hdf5", "synth_s11", None),
    ("edge_s3.hdf5", "edge_s3", None),
    ("rs_can_s99_slim.hdf5", "rs_can_s99", None),
    ("synth_s11.hdf5", "vl_synth_s11", "vl_synth_s11"),
]
KINDS = {1: "closing", 2: "opening"}


def fixture_records(stem: str, preset: str) -> list[dict]:
    path = FIXTURES / f"ref_{stem}_{preset}.jsonl"
    assert path.is_file(), f"the authors' fixture {path} is missing (tests/fixtures is part of the repository)"
    lines = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    return [r for r in lines if not r.get("summary")]


def signature_text(signature) -> str:
    """The fixture's signature notation: 'x+1z-2' for the axes that move."""
    return "".join(f"{axis}{'+' if v > 0 else '-'}{abs(int(v))}" for axis, v in zip("xyz", signature) if v != 0)


def authors_view(labels: keypose.DemoLabels) -> dict:
    """One labelled demo in the fixture's terms: the authors number a change between frames
    i and i + 1 as step i + 1, so every interval bound is the frame plus one."""
    if not labels.arrays:
        return {"movement": [], "gripper": [], "events": [], "keyposes": []}
    a = labels.arrays
    movement = [
        [int(s) + 1, int(e) + 1, "moving" if any(sig) else "stable", signature_text(sig), round(float(speed), 4)]
        for (s, e), sig, speed in zip(a["timeline"], a["timeline_signatures"], a["timeline_speed"])
    ]
    gripper = [[int(s) + 1, int(e) + 1, KINDS[int(k)]] for (s, e), k in zip(a["gripper_intervals"], a["gripper_kinds"])]
    events = [(e.primitive, e.frame) for e in labels.events]
    keyposes = [labels.events[i].frame for i in a["keypose_events"]]
    return {"movement": movement, "gripper": gripper, "events": events, "keyposes": keyposes}


def expected_view(record: dict) -> dict:
    events = [(ALIASES.get(e["type"], e["type"]), e["corrected_frame_idx"]) for e in record["events"]]
    return {
        "movement": record["movement"],
        "gripper": record["gripper"],
        "events": events,
        "keyposes": record["keyposes"]["frames"],
    }


@pytest.mark.parametrize("preset", ["can", "square"])
@pytest.mark.parametrize("source, stem, answers", CASES, ids=[c[1] for c in CASES])
def test_reference_mode_is_the_authors_labeller(source, stem, answers, preset):
    records = fixture_records(stem, preset)
    config = keypose.preset(preset, **AUTHORS_REFERENCE)
    path = FIXTURES / source
    if answers is None:
        result = keypose.label(path, task=preset, workflow="auto", config=config, progress=False)
        labelled = {d.name: d for d in result.demos}
    else:
        labelled = {}
        for record in records:
            workflow = Workflow.load(FIXTURES / answers / f"{record['demo']}.json", ordered=False)
            labelled[record["demo"]] = keypose.label(
                path, task=preset, workflow=workflow, config=config, demos=[record["demo"]], progress=False
            ).demos[0]
    assert sorted(labelled) == sorted(r["demo"] for r in records)
    differing = []
    for record in records:
        got, want = authors_view(labelled[record["demo"]]), expected_view(record)
        for key in want:
            if got[key] != want[key]:
                differing.append(
                    f"{record['demo']} (T={record['T']}) {key}:\n  keypose {got[key]}\n  authors {want[key]}"
                )
    assert not differing, f"{len(differing)} differences:\n" + "\n".join(differing[:5])


def test_fixture_covers_the_edge_cases():
    """The edge file holds what it says (its README): a release-only demo, a constant gripper
    and a demo that ends holding, so the parity above covers those rules."""
    kinds = {r["gt"]["kind"] for r in fixture_records("edge_s3", "can")}
    assert {"release_only", "const_closed", "const_open", "ends_holding", "short_T1"} <= kinds
