"""Training data from label files, the consistency-training schedules, a tiny training run
(reproducible, resumable, checkpointed), C++ parity on trained weights, the quality
measurements and the `keypose train/export/assess predictor` commands."""

from __future__ import annotations

import math
import re
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch

import keypose
from keypose import DatasetError, KeyposeError, cli
from keypose.geometry import quat_to_matrix, r6d_to_matrix, rotation_angle_deg
from keypose.predictor import Predictor, TorchPredictor, load_training_data
from keypose.predictor.evaluate import SQUARE_MODE_HEADINGS, assess_predictor, classify_modes
from keypose.predictor.model import KeyposeConsistencyModel, PredictorConfig
from keypose.predictor.training import (
    TrainConfig,
    discretisation,
    karras_sigmas,
    load_checkpoint,
    lognormal_index_probs,
    model_from_checkpoint,
    pseudo_huber,
    target_decay,
    train_predictor,
)
from keypose.sim.synthetic import write_synthetic_dataset

TINY = dict(embed_dim=16, hidden_dim=32, num_blocks=1, fourier_dim=8)


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def labelled(tmp_path_factory) -> tuple[Path, Path]:
    folder = tmp_path_factory.mktemp("predictor")
    dataset = write_synthetic_dataset(folder / "synthetic.hdf5", n_demos=10, seed=4, kinds=("pick_place", "hesitant"))
    labels = keypose.write_labels(keypose.label(dataset, task="can", progress=False), folder / "labels.hdf5")
    return dataset, labels


def tiny_train_config(**kw) -> TrainConfig:
    base = dict(
        steps=40,
        batch_size=64,
        lr=1e-3,
        warmup_steps=5,
        eval_every=20,
        checkpoint_every=20,
        eval_max_rows=64,
        eval_candidates=4,
        device="cpu",
    )
    return TrainConfig(**{**base, **kw})


@pytest.fixture(scope="module")
def trained(labelled, tmp_path_factory) -> tuple[Path, dict]:
    _, labels = labelled
    ckpt = tmp_path_factory.mktemp("trained") / "tiny.ckpt"
    state = train_predictor(
        labels,
        ckpt,
        model_config=PredictorConfig(**TINY),
        train_config=tiny_train_config(),
        progress=False,
        log=lambda m: None,
    )
    return ckpt, state


# ------------------------------------------------------------------------------------------
# Data
# ------------------------------------------------------------------------------------------


def test_training_rows_from_labels_and_dataset(labelled):
    dataset, labels = labelled
    data = load_training_data(labels)  # the dataset is found beside the label file
    assert data.dataset_path == dataset
    assert data.valid == ["demo_9"]  # the dataset's mask/valid
    assert len(data.train) == 9 and not data.skipped
    obs, kp, stage = data.rows("train")
    assert obs.shape[1] == 23 and kp.shape[1] == 11 and obs.dtype == np.float32
    assert len(obs) == len(kp) == len(stage) == sum(len(data.demos[n]) for n in data.train)
    assert obs.min() >= -1.0 - 1e-6 and obs.max() <= 1.0 + 1e-6  # fitted on the training demos
    assert np.abs(kp).max() <= 1.0 + 1e-6  # the label file's normaliser covers every keypose
    assert data.num_stages == int(stage.max()) + 1 == 4
    with h5py.File(dataset, "r") as f:
        d = f["data/demo_0/obs"]
        first = np.concatenate(
            [d["object"][0], d["robot0_eef_pos"][0], d["robot0_eef_quat"][0], d["robot0_gripper_qpos"][0]]
        )
    np.testing.assert_allclose(data.demos["demo_0"].obs[0], first)
    lab = keypose.read_labels(labels)
    np.testing.assert_allclose(data.demos["demo_0"].next_keypose, lab["demos"]["demo_0"]["next_keypose"])
    assert "train" in data.summary()


def test_split_without_a_mask_is_a_seeded_draw(labelled):
    _, labels = labelled
    a = load_training_data(labels, use_mask=False, valid_fraction=0.3, seed=1)
    b = load_training_data(labels, use_mask=False, valid_fraction=0.3, seed=1)
    assert a.valid == b.valid and len(a.valid) == 3 and not set(a.valid) & set(a.train)


def test_dataset_errors_name_the_file(labelled, tmp_path):
    dataset, labels = labelled
    moved = tmp_path / "labels.hdf5"
    moved.write_bytes(labels.read_bytes())
    with pytest.raises(DatasetError, match="is not in .*; pass the dataset path"):
        load_training_data(moved)
    other = write_synthetic_dataset(tmp_path / "other.hdf5", n_demos=10, seed=99)
    with pytest.raises(DatasetError, match="differs from the one labels.hdf5 was labelled from"):
        load_training_data(moved, other)
    assert load_training_data(moved, dataset).train  # explicit path
    with pytest.raises(DatasetError, match="no such label file"):
        load_training_data(tmp_path / "nope.hdf5")
    with pytest.raises(DatasetError, match="no such dataset"):
        load_training_data(moved, tmp_path / "nope.hdf5")
    broken = tmp_path / "broken.hdf5"
    broken.write_bytes(dataset.read_bytes())
    with h5py.File(broken, "a") as f:
        del f["data/demo_3/obs/object"]
    with pytest.raises(DatasetError, match="demo_3: missing 'obs/object'"):
        load_training_data(moved, broken, check_hash=False)


def test_flagged_demos_are_left_out(labelled, tmp_path):
    dataset, labels = labelled
    copy = tmp_path / "flagged.hdf5"
    copy.write_bytes(labels.read_bytes())
    with h5py.File(copy, "a") as f:
        i = [n.decode() for n in f["demos/name"][()]].index("demo_2")
        f["demos/status"][i] = "flagged"
        f["demos/problems"][i] = '["test"]'
    data = load_training_data(copy, dataset)
    assert "demo_2" not in data.demos and data.skipped == {"demo_2": "flagged: test"}


# ------------------------------------------------------------------------------------------
# Schedules and the model
# ------------------------------------------------------------------------------------------


def test_ict_schedules():
    total = 8000
    assert discretisation(0, total, 10, 1280) == 11
    assert discretisation(total - 1, total, 10, 1280) == 1281
    steps = [discretisation(k, total, 10, 1280) for k in range(total)]
    assert steps == sorted(steps) and len(set(steps)) == 8  # 10, 20, ..., 1280
    s = karras_sigmas(11, 0.002, 80.0, 7.0)
    assert s[0] == pytest.approx(0.002) and s[-1] == pytest.approx(80.0) and (np.diff(s) > 0).all()
    p = lognormal_index_probs(karras_sigmas(1281, 0.002, 80.0, 7.0), -1.1, 2.0)
    assert p.shape == (1280,) and p.sum() == pytest.approx(1.0) and (p >= 0).all()
    assert target_decay(11, 10, 0.9) == pytest.approx(0.9)
    assert target_decay(1281, 10, 0.9) == pytest.approx(math.exp(10 * math.log(0.9) / 1280))
    assert target_decay(11, 10, 0.0) == 0.0
    a, b = torch.zeros(2, 11), torch.zeros(2, 11)
    assert pseudo_huber(a, b, 0.1).abs().max() == 0
    b[0, 0] = 100.0
    assert float(pseudo_huber(a, b, 0.1)[0]) == pytest.approx(100.0, abs=0.11)


def test_boundary_condition_and_bad_config():
    model = KeyposeConsistencyModel(PredictorConfig(**TINY))
    x = torch.randn(3, 5, 11)
    out = model(x, torch.full((3,), 0.002), torch.randn(3, 23))
    assert torch.equal(out, x)  # c_skip(sigma_min) = 1, c_out(sigma_min) = 0
    with pytest.raises(ValueError, match="activation"):
        PredictorConfig(activation="tanh")
    with pytest.raises(ValueError, match="confidence_sigma"):
        PredictorConfig(confidence_sigma=100.0)
    with pytest.raises(ValueError, match="unknown fields"):
        PredictorConfig.from_dict({"width": 3})


# ------------------------------------------------------------------------------------------
# Training
# ------------------------------------------------------------------------------------------


def test_training_writes_checkpoints_and_is_reproducible(labelled, trained, tmp_path):
    _, labels = labelled
    ckpt, state = trained
    assert ckpt.exists() and state["step"] == 40
    saved = load_checkpoint(ckpt)
    assert saved["step"] == 40 and len(saved["history"]) == 2
    assert all(np.isfinite(h["loss_kp"]) for h in saved["history"])
    assert 0.0 <= saved["history"][-1]["valid_stage_acc"] <= 1.0
    again = train_predictor(
        labels,
        tmp_path / "again.ckpt",
        model_config=PredictorConfig(**TINY),
        train_config=tiny_train_config(),
        progress=False,
        log=lambda m: None,
    )
    for key, value in state["ema"].items():
        assert torch.equal(value, again["ema"][key]), key


def test_resume_continues_where_the_checkpoint_stopped(labelled, trained, tmp_path):
    _, labels = labelled
    ckpt, state = trained
    cont = train_predictor(
        labels,
        tmp_path / "cont.ckpt",
        train_config=tiny_train_config(steps=50),
        resume=ckpt,
        progress=False,
        log=lambda m: None,
    )
    assert cont["step"] == 50 and len(cont["history"]) == 3


def test_an_interrupted_run_resumed_equals_an_uninterrupted_one(labelled, tmp_path):
    _, labels = labelled
    config = tiny_train_config(steps=50)
    whole = train_predictor(
        labels,
        tmp_path / "whole.ckpt",
        model_config=PredictorConfig(**TINY),
        train_config=config,
        progress=False,
        log=lambda m: None,
    )
    calls = []

    def stop_at_the_second_evaluation(message):
        calls.append(message)
        if len(calls) == 2:  # step 40, before its checkpoint: the file holds step 20
            raise KeyboardInterrupt

    cut = tmp_path / "cut.ckpt"
    with pytest.raises(KeyboardInterrupt):
        train_predictor(
            labels,
            cut,
            model_config=PredictorConfig(**TINY),
            train_config=config,
            progress=False,
            log=stop_at_the_second_evaluation,
        )
    assert load_checkpoint(cut)["step"] == 20
    resumed = train_predictor(
        labels, tmp_path / "resumed.ckpt", train_config=config, resume=cut, progress=False, log=lambda m: None
    )
    for key, value in whole["ema"].items():
        assert torch.equal(resumed["ema"][key], value), key
    with pytest.raises(KeyposeError, match="not a keypose predictor checkpoint"):
        bogus = tmp_path / "bogus.ckpt"
        torch.save({"hello": 1}, bogus)
        load_checkpoint(bogus)
    with pytest.raises(KeyposeError, match="not a readable checkpoint"):
        junk = tmp_path / "junk.ckpt"
        junk.write_bytes(b"junk")
        load_checkpoint(junk)


def test_resume_refuses_other_data(labelled, trained, tmp_path):
    dataset, _ = labelled
    ckpt, _ = trained
    fewer = keypose.write_labels(
        keypose.label(dataset, task="can", demos=[f"demo_{i}" for i in range(8)], progress=False),
        tmp_path / "fewer.hdf5",
    )
    with pytest.raises(KeyposeError, match=r"cannot resume: the label file \(sha256\) differ"):
        train_predictor(
            fewer,
            tmp_path / "x.ckpt",
            dataset=dataset,
            train_config=tiny_train_config(steps=50),
            resume=ckpt,
            progress=False,
            log=lambda m: None,
        )


@pytest.mark.parametrize("name", ["eval_every", "checkpoint_every"])
def test_zero_intervals_are_refused(labelled, tmp_path, name):
    _, labels = labelled
    with pytest.raises(KeyposeError, match=f"{name} must be a whole number >= 1, got 0"):
        train_predictor(
            labels,
            tmp_path / "x.ckpt",
            model_config=PredictorConfig(**TINY),
            train_config=tiny_train_config(**{name: 0}),
            progress=False,
            log=lambda m: None,
        )


@pytest.mark.parametrize(
    "override, message",
    [
        ({"lr": float("nan")}, "lr must be a positive number, got nan"),
        ({"ema_decay": 1.0}, "ema_decay must be in [0, 1), got 1.0"),
        ({"s1": 5}, "s1 must be a whole number > s0, got 5"),
    ],
)
def test_bad_training_settings_are_refused(override, message):
    with pytest.raises(KeyposeError, match=re.escape(message)):
        tiny_train_config(**override)


def test_cpp_matches_pytorch_on_trained_weights(trained, tmp_path):
    from keypose.predictor.export import export_predictor_checkpoint

    _, state = trained
    path = tmp_path / "trained.kpw"
    export_predictor_checkpoint(model_from_checkpoint(state), state, path)
    cpp, ref = Predictor(path), TorchPredictor(path)
    assert cpp.header["training"]["step"] == 40
    assert cpp.header["training"]["valid_demos"] == ["demo_9"]
    rng = np.random.default_rng(0)
    lo = np.asarray(cpp.header["normaliser"]["observation"]["low"])
    hi = np.asarray(cpp.header["normaliser"]["observation"]["high"])
    obs = lo + (hi - lo) * rng.uniform(-0.1, 1.1, (6, 23))
    z = rng.standard_normal((6, 24, 11)).astype(np.float32)
    eps = rng.standard_normal((6, 24, 11)).astype(np.float32)
    a, b = cpp.sample_with_noise(obs, z, eps), ref.sample_with_noise(obs, z, eps)
    for key in ("keyposes", "keyposes_normalised", "confidence", "stage_probs"):
        assert np.abs(getattr(a, key) - getattr(b, key)).max() <= 1e-5, key
    assert (np.abs(a.stage_logits - b.stage_logits) / np.maximum(1.0, np.abs(b.stage_logits))).max() <= 1e-5
    assert (a.stage == b.stage).all()


# ------------------------------------------------------------------------------------------
# Quality measurements
# ------------------------------------------------------------------------------------------


def test_rotation_helpers_and_mode_classifier():
    rng = np.random.default_rng(0)
    q = rng.standard_normal((5, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    r = quat_to_matrix(q)
    assert np.allclose(np.einsum("nij,nkj->nik", r, r), np.eye(3), atol=1e-12)
    np.testing.assert_allclose(r6d_to_matrix(np.concatenate([r[:, :, 0], r[:, :, 1]], axis=1)), r, atol=1e-12)
    assert np.allclose(rotation_angle_deg(r, r), 0.0, atol=1e-5)
    rz = quat_to_matrix(np.array([0.0, 0.0, np.sin(0.25), np.cos(0.25)]))  # 0.5 rad about z
    assert rotation_angle_deg(rz, np.eye(3)) == pytest.approx(np.degrees(0.5))

    # Gripper pointing down with heading psi, nut heading psi + 0.3 in the observation: a
    # candidate with gripper heading h implies nut heading h + 0.3.
    def zrot(a):
        return np.array([0.0, 0.0, np.sin(a / 2), np.cos(a / 2)])

    down = np.array([1.0, 0.0, 0.0, 0.0])
    obs = np.zeros(23)
    obs[10:14] = zrot(0.2 + 0.3)
    eef = keypose.sim.synthetic._quat_mul(zrot(0.2), down)
    obs[17:21] = eef
    cands = np.stack(
        [
            quat_to_matrix(keypose.sim.synthetic._quat_mul(zrot(SQUARE_MODE_HEADINGS[m] - 0.3), down))
            for m in (0, 1, 2, 1)
        ]
    )
    assert classify_modes(cands[None], obs[None]).tolist() == [[0, 1, 2, 1]]


def test_assess_reports_stage_and_pose_errors(labelled, trained, tmp_path):
    from keypose.predictor.export import export_predictor_checkpoint

    _, labels = labelled
    _, state = trained
    path = export_predictor_checkpoint(model_from_checkpoint(state), state, tmp_path / "w.kpw")
    result = assess_predictor(path, labels, candidates=8, stride=5)
    m = result.metrics
    assert m["demos"] == 1 and m["states"] > 5 and m["candidates"] == 8
    assert 0.0 <= m["stage_accuracy"] <= 1.0
    assert 0.0 <= m["pos_best_cm"] <= m["pos_mean_cm"] and m["rot_best_deg"] <= m["rot_mean_deg"]
    assert "modes" not in m  # synthetic demos carry no insertion mode
    assert "stage accuracy" in result.table()


# ------------------------------------------------------------------------------------------
# Command line
# ------------------------------------------------------------------------------------------


def test_train_export_assess_commands(labelled, tmp_path, capsys):
    _, labels = labelled
    ckpt = tmp_path / "cli.ckpt"
    args = [
        "train",
        "predictor",
        str(labels),
        "-o",
        str(ckpt),
        "--steps",
        "20",
        "--embed-dim",
        "16",
        "--hidden-dim",
        "32",
        "--blocks",
        "1",
        "--batch-size",
        "32",
        "--eval-every",
        "10",
        "--quiet",
    ]
    assert cli.main(args) == 0
    out = capsys.readouterr().out
    assert "wrote" in out and ckpt.exists() and ckpt.with_suffix(".kpw").exists()
    assert Predictor(ckpt.with_suffix(".kpw")).header["architecture"]["embed_dim"] == 16
    weights = tmp_path / "exported.kpw"
    assert cli.main(["export", "predictor", str(ckpt), "-o", str(weights), "--confidence-sigma", "0.5"]) == 0
    assert Predictor(weights).header["consistency"]["confidence_sigma"] == 0.5
    report = tmp_path / "quality.json"
    assert (
        cli.main(
            [
                "assess",
                "predictor",
                str(weights),
                str(labels),
                "--candidates",
                "4",
                "--stride",
                "10",
                "--json",
                str(report),
                "--quiet",
            ]
        )
        == 0
    )
    assert "most confident" in capsys.readouterr().out and report.exists()


def test_commands_report_bad_input(labelled, tmp_path, capsys):
    _, labels = labelled
    assert cli.main(["train", "predictor", str(tmp_path / "none.hdf5"), "-o", str(tmp_path / "c.ckpt")]) == 2
    assert "no such label file" in capsys.readouterr().err
    assert cli.main(["export", "predictor", str(tmp_path / "none.ckpt"), "-o", str(tmp_path / "w.kpw")]) == 2
    assert "no such checkpoint" in capsys.readouterr().err
    bad = tmp_path / "bad.kpw"
    bad.write_bytes(b"garbage")
    assert cli.main(["assess", "predictor", str(bad), str(labels)]) == 2
    assert "wrong magic" in capsys.readouterr().err
    assert (
        cli.main(["train", "predictor", str(labels), "-o", str(tmp_path / "c.ckpt"), "--embed-dim", "0", "--quiet"])
        == 2
    )
    assert "embed_dim must be positive" in capsys.readouterr().err
    clash = tmp_path / "model.kpw"
    assert cli.main(["train", "predictor", str(labels), "-o", str(clash), "--quiet"]) == 2
    assert "would both be" in capsys.readouterr().err and not clash.exists()
