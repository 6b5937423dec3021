"""A generated corpus of damaged files, tried on every reader a user reaches.

The generator starts from good files made here (a robomimic dataset, its label file, a
reachability map, a weight file) and damages each in seeded ways: truncation at several
points, flipped bytes across the file, a zeroed block. Every case must end in one of the
project's errors with a message that names the file (never another exception, never a crash),
or, for a dataset whose damage leaves it readable, in a label run that succeeds or flags the
damaged demos; the damaged input is never modified and a failed run writes no output.

Then property-based tests (hypothesis) of the label and map readers: what the writers write,
the readers give back; any damage to a map or weight file is refused (their checksums).
"""

from __future__ import annotations

import hashlib
import shutil
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import keypose
import keypose.reach as reach
from keypose.cli import main as cli_main
from keypose.predictor import WeightFileError, read_weight_file, write_weight_file
from keypose.sim.synthetic import write_synthetic_dataset

ROOT = Path(__file__).resolve().parents[2]
ARM = ROOT / "tests" / "cpp" / "data" / "reach_arm.xml"


# ---------------------------------------------------------------------------------------------
# The corpus generator


@dataclass(frozen=True)
class Damage:
    name: str
    kind: str  # "truncate", "truncate_at", "flip", "flip_at" or "zero"
    where: float  # fraction of the file (a byte offset for the "_at" kinds)
    seed: int = 0


def damages(flips: int = 12) -> list[Damage]:
    """Truncations at 0, a few bytes, and fractions of the file; seeded byte flips spread over
    the whole file; a zeroed block in the middle."""
    out = [Damage("empty", "truncate_at", 0), Damage("first 7 bytes", "truncate_at", 7)]
    out += [Damage(f"truncated at {f:.0%}", "truncate", f) for f in (0.1, 0.5, 0.9, 0.999)]
    out += [Damage(f"flip {i}", "flip", (i + 0.5) / flips, seed=i) for i in range(flips)]
    # The first 2 KiB hold the formats' own bookkeeping (HDF5's superblock and root object
    # headers, the maps' and weight files' headers), which the spread flips above rarely hit.
    out += [Damage(f"flip at byte {b}", "flip_at", b, seed=b) for b in (9, 40, 100, 300, 700, 1500)]
    out += [Damage("zeroed block", "zero", 0.5)]
    return out


def damaged_copy(good: Path, damage: Damage, folder: Path) -> Path:
    data = bytearray(good.read_bytes())
    n = len(data)
    if damage.kind == "truncate_at":
        data = data[: int(damage.where)]
    elif damage.kind == "truncate":
        data = data[: min(n - 1, int(round(damage.where * n)))]
    elif damage.kind in ("flip", "flip_at"):
        rng = np.random.default_rng(damage.seed)
        at = min(n - 1, int(damage.where if damage.kind == "flip_at" else damage.where * n))
        data[at] ^= int(rng.integers(1, 256))
    else:
        at = int(damage.where * n)
        data[at : at + 512] = bytes(len(data[at : at + 512]))
    path = folder / f"{good.stem}.{damage.name.replace(' ', '_').replace('%', 'pc')}{good.suffix}"
    path.write_bytes(bytes(data))
    return path


def sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


# ---------------------------------------------------------------------------------------------
# Good files


@pytest.fixture(scope="module")
def good(tmp_path_factory) -> dict[str, Path]:
    folder = tmp_path_factory.mktemp("good")
    dataset = write_synthetic_dataset(folder / "demos.hdf5", n_demos=3, seed=5)
    labels = keypose.write_labels(keypose.label(dataset, task="can", progress=False), folder / "labels.hdf5")
    m = reach.build(
        model=reach.RobotModel(ARM),
        resolution=0.15,
        orientation_steps=2,
        samples=20_000,
        ik_rounds=1,
        seed=1,
        threads=1,
        progress=False,
    )
    m.save(folder / "arm.kpreach")
    rng = np.random.default_rng(0)
    weights = write_weight_file(
        folder / "tiny.kpw",
        {"model": "corpus", "architecture": {"width": 4}},
        {"a.weight": rng.normal(size=(4, 3)).astype(np.float32), "a.bias": rng.normal(size=4).astype(np.float32)},
    )
    return {"dataset": dataset, "labels": labels, "map": folder / "arm.kpreach", "weights": weights}


CORPUS = damages()


# ---------------------------------------------------------------------------------------------
# Every reader on every damage


@pytest.mark.parametrize("damage", CORPUS, ids=[d.name for d in CORPUS])
def test_damaged_dataset_is_labelled_flagged_or_refused(good, damage, tmp_path, capsys):
    bad = damaged_copy(good["dataset"], damage, tmp_path)
    before = sha256(bad)
    out = tmp_path / "out.hdf5"
    rc = cli_main(["label", str(bad), "--task", "can", "-o", str(out), "--quiet"])
    err = capsys.readouterr().err
    assert sha256(bad) == before, "the input was modified"
    assert "Traceback" not in err
    if rc == 0:
        result = keypose.read_labels(out)  # what was written reads back
        assert set(result["demos"]) <= {"demo_0", "demo_1", "demo_2"}
    else:
        assert rc == 2, err
        assert bad.name in err, err  # the message names the file
        assert not out.exists()


@pytest.mark.parametrize("damage", CORPUS, ids=[d.name for d in CORPUS])
def test_damaged_label_file_is_refused_or_reads(good, damage, tmp_path):
    bad = damaged_copy(good["labels"], damage, tmp_path)
    before = sha256(bad)
    try:
        stored = keypose.read_labels(bad)
    except keypose.KeyposeError as error:
        assert bad.name in str(error), str(error)
    else:  # a flip inside array data can leave a readable file
        assert set(stored["demos"]) == {"demo_0", "demo_1", "demo_2"}
    assert sha256(bad) == before


@pytest.mark.parametrize("damage", CORPUS, ids=[d.name for d in CORPUS])
def test_damaged_map_is_refused(good, damage, tmp_path):
    bad = damaged_copy(good["map"], damage, tmp_path)
    before = sha256(bad)
    with pytest.raises(reach.ReachMapError) as caught:
        reach.load(bad)
    assert str(bad) in str(caught.value) or bad.name in str(caught.value), str(caught.value)
    assert sha256(bad) == before


@pytest.mark.parametrize("damage", CORPUS, ids=[d.name for d in CORPUS])
def test_damaged_weight_file_is_refused(good, damage, tmp_path):
    bad = damaged_copy(good["weights"], damage, tmp_path)
    before = sha256(bad)
    with pytest.raises(WeightFileError) as caught:
        read_weight_file(bad)
    assert bad.name in str(caught.value), str(caught.value)
    assert sha256(bad) == before


def test_the_corpus_damages_every_region_of_each_file(good, tmp_path):
    """The generator is not a no-op: every case differs from the good file, and the flips
    land in the first, middle and last tenth of it."""
    for path in good.values():
        size = path.stat().st_size
        flipped = []
        for d in CORPUS:
            bad = damaged_copy(path, d, tmp_path)
            assert bad.read_bytes() != path.read_bytes(), (path.name, d.name)
            if d.kind == "flip":  # the spread flips
                a, b = np.frombuffer(path.read_bytes(), np.uint8), np.frombuffer(bad.read_bytes(), np.uint8)
                flipped.append(int(np.flatnonzero(a != b)[0]) / size)
        assert min(flipped) < 0.1 and max(flipped) > 0.9


# ---------------------------------------------------------------------------------------------
# Properties of the readers

SETTINGS = settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


@pytest.mark.parametrize(
    "kind, read, error", [("map", reach.load, reach.ReachMapError), ("weights", read_weight_file, WeightFileError)]
)
@SETTINGS
@given(at=st.integers(min_value=0), xor=st.integers(min_value=1, max_value=255))
def test_any_single_byte_change_is_refused(good, tmp_path_factory, kind, read, error, at, xor):
    """Maps and weight files carry checksums (and checked padding): no changed byte passes."""
    data = bytearray(good[kind].read_bytes())
    data[at % len(data)] ^= xor
    bad = tmp_path_factory.mktemp(kind) / f"bad{good[kind].suffix}"
    bad.write_bytes(bytes(data))
    with pytest.raises(error):
        read(bad)


@SETTINGS
@given(
    tensors=st.dictionaries(
        st.from_regex(r"[a-z][a-z0-9_.]{0,20}", fullmatch=True),
        st.lists(st.integers(min_value=1, max_value=5), min_size=1, max_size=3),
        min_size=1,
        max_size=5,
    ),
    header=st.dictionaries(
        st.from_regex(r"[a-z]{1,8}", fullmatch=True),
        st.one_of(
            st.integers(-(2**53), 2**53),
            st.text(max_size=20),
            st.booleans(),
            st.floats(allow_nan=False, allow_infinity=False),
        ),
        max_size=5,
    ),
)
def test_weight_files_read_back_what_was_written(tmp_path_factory, tensors, header):
    rng = np.random.default_rng(len(tensors))
    arrays = {name: rng.normal(size=shape).astype(np.float32) for name, shape in tensors.items()}
    path = write_weight_file(tmp_path_factory.mktemp("w") / "w.kpw", header, arrays)
    got_header, got = read_weight_file(path)
    assert {k: got_header[k] for k in header} == header
    assert got.keys() == arrays.keys()
    for name, value in arrays.items():
        np.testing.assert_array_equal(got[name], value)


@SETTINGS
@given(
    demo=st.sampled_from(["demo_0", "demo_1", "demo_2"]), key=st.sampled_from(["events", "keyposes", "stage", "status"])
)
def test_label_files_read_back_what_the_labeller_found(good, demo, key):
    result = keypose.label(good["dataset"], task="can", progress=False)
    stored = keypose.read_labels(good["labels"])["demos"][demo]
    found = result[demo]
    if key == "events":
        assert [(e["primitive"], e["frame"]) for e in stored["events"]] == [
            (e.primitive, e.frame) for e in found.events
        ]
    elif key == "keyposes":
        np.testing.assert_array_equal(stored["keyposes"], found.keyposes)
    elif key == "stage":
        np.testing.assert_array_equal(stored["stage"], found["stage"])
    else:
        assert stored["status"] == found.status


def test_a_demo_stored_where_a_group_belongs_is_flagged(good, tmp_path):
    """One broken demo among good ones: the others are still labelled."""
    data = tmp_path / "mixed.hdf5"
    shutil.copy(good["dataset"], data)
    with h5py.File(data, "r+") as f:
        del f["data/demo_1"]
        f["data/demo_1"] = np.zeros(3)
    result = keypose.label(data, task="can", progress=False)
    assert result["demo_0"].status == "ok"
    assert result["demo_1"].status != "ok"
