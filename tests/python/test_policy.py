"""Diffusion policies: training windows against diffusion_policy's sampler semantics, the action
conversion, the C++ schedulers against diffusers, the C++ engine against PyTorch on trained
weights, exact resume, the Python API's checks, and the `keypose train/export/assess policy`
commands."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

import keypose
from keypose import KeyposeError, _core, cli
from keypose.nn import WeightFileError, read_weight_file, write_weight_file
from keypose.policy import (
    PRESETS,
    DiffusionTransformer,
    Policy,
    PolicyConfig,
    PolicyWindows,
    TorchPolicy,
    load_policy_dataset,
    window_indices,
)
from keypose.policy.dataset import axis_angle_to_r6d
from keypose.policy.engine import diffusers_step_noise
from keypose.policy.export import export_checkpoint
from keypose.policy.training import PolicyTrainConfig, ema_decay, load_policy_checkpoint, train_policy
from keypose.sim.synthetic import write_synthetic_dataset

TINY = dict(n_layer=2, n_emb=32, n_head=4, p_drop_attn=0.1)


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def labelled(tmp_path_factory) -> tuple[Path, Path]:
    folder = tmp_path_factory.mktemp("policy")
    dataset = write_synthetic_dataset(folder / "synthetic.hdf5", n_demos=8, seed=7, kinds=("pick_place", "hesitant"))
    labels = keypose.write_labels(keypose.label(dataset, task="can", progress=False), folder / "labels.hdf5")
    return dataset, labels


def tiny_train(**kw) -> PolicyTrainConfig:
    return PolicyTrainConfig(
        **{**dict(epochs=3, batch_size=64, lr=1e-3, warmup_steps=5, checkpoint_every=1, device="cpu"), **kw}
    )


@pytest.fixture(scope="module")
def trained(labelled, tmp_path_factory) -> dict:
    """A tiny KP and DP policy trained on the synthetic demos, exported."""
    _, labels = labelled
    folder = tmp_path_factory.mktemp("trained")
    data = load_policy_dataset(labels)
    out = {}
    for kind in ("kp", "dp"):
        state = train_policy(
            data,
            folder / f"{kind}.ckpt",
            model_config=PolicyConfig(kind=kind, **TINY),
            train_config=tiny_train(),
            progress=False,
            log=lambda m: None,
        )
        out[kind] = export_checkpoint(state, folder / f"{kind}.kpw")
    return out


# ------------------------------------------------------------------------------------------
# Data
# ------------------------------------------------------------------------------------------


def sequence_sampler_windows(length: int, horizon: int, pad_before: int, pad_after: int) -> np.ndarray:
    """diffusion_policy's SequenceSampler, read from its description: buffer slices padded by
    repeating the first and last sample (independent of window_indices)."""
    steps = np.arange(length)
    out = []
    for idx in range(-pad_before, length - horizon + pad_after + 1):
        start, end = max(idx, 0), min(idx + horizon, length)
        data = list(steps[start:end])
        sample_start = start - idx
        data = [data[0]] * sample_start + data
        data = data + [data[-1]] * (horizon - len(data))
        out.append(data)
    return np.asarray(out)


@pytest.mark.parametrize("length", [1, 5, 9, 10, 11, 37])
def test_windows_pad_like_diffusion_policy(length):
    got = window_indices(length, horizon=10, n_obs_steps=2, n_action_steps=8)
    if length - 10 + 7 + 1 + 1 >= 1:
        np.testing.assert_array_equal(got, sequence_sampler_windows(length, 10, 1, 7))
    assert got.min() >= 0 and got.max() <= length - 1
    assert got[0, 0] == 0 and got[0, 1] == 0  # the first window repeats the first step


def test_axis_angle_to_r6d_against_scipy():
    rng = np.random.default_rng(0)
    v = rng.normal(size=(50, 3)) * rng.uniform(0, 3, size=(50, 1))
    v[0] = 0.0
    m = Rotation.from_rotvec(v).as_matrix()
    np.testing.assert_allclose(axis_angle_to_r6d(v), np.concatenate([m[:, :, 0], m[:, :, 1]], axis=1), atol=1e-12)


def test_policy_dataset_windows_and_normalisers(labelled):
    dataset, labels = labelled
    data = load_policy_dataset(labels)
    assert data.valid == ["demo_7"] and len(data.train) == 7
    # positions min-max; rotation and gripper untouched (diffusion_policy's abs-action normaliser)
    assert np.all(data.action_norm.low[3:] == -1) and np.all(data.action_norm.high[3:] == 1)
    raw = np.concatenate([data.actions[n] for n in data.train])
    np.testing.assert_allclose(data.action_norm.low[:3], raw[:, :3].min(axis=0))
    kp = PolicyConfig(kind="kp")
    part = data.split("train", kp)
    assert part.action.shape[1] == 10 and np.abs(part.action[:, :3]).max() <= 1 + 1e-6
    np.testing.assert_allclose(part.action[:, 3:], raw[:, 3:], atol=1e-6)
    rows = np.arange(len(part))
    cond = part.condition(rows[:5], kp)
    assert cond.shape == (5, 2, 34)
    assert part.condition(rows[:5], PolicyConfig(kind="dp")).shape == (5, 2, 23)
    # The torch Dataset hands out the same windows, and DataLoader batches them.
    windows = PolicyWindows(data, kp)
    item = windows[3]
    np.testing.assert_array_equal(item["cond"].numpy(), part.condition(np.array([3]), kp)[0])
    np.testing.assert_array_equal(item["action"].numpy(), part.actions(np.array([3]))[0])
    batch = next(iter(torch.utils.data.DataLoader(windows, batch_size=16)))
    assert batch["cond"].shape == (16, 2, 34) and batch["action"].shape == (16, 10, 10)
    with pytest.raises(IndexError):
        windows[len(windows)]
    # Windows never cross demos.
    owner = part.demo_of_window
    starts = np.cumsum([0] + [len(data.base.demos[n]) for n in part.demo_names])
    for w in (0, len(part) // 2, len(part) - 1):
        assert starts[owner[w]] <= part.windows[w].min() and part.windows[w].max() < starts[owner[w] + 1]


def test_paper_preset_has_the_papers_size():
    n = DiffusionTransformer(PolicyConfig(kind="kp", **PRESETS["paper"]["model"])).num_parameters()
    assert abs(n - 8.97e6) < 0.01e6  # the paper: about 8.97 M


def test_config_checks():
    with pytest.raises(ValueError, match="kind"):
        PolicyConfig(kind="bc")
    with pytest.raises(ValueError, match="multiple of n_head"):
        PolicyConfig(n_emb=30, n_head=4)
    with pytest.raises(ValueError, match="exceeds the horizon"):
        PolicyConfig(horizon=8, n_action_steps=8)
    with pytest.raises(KeyposeError, match="lr"):
        PolicyTrainConfig(lr=float("nan"))


def test_ema_decay_is_diffusion_policys_warmup():
    assert ema_decay(1, 0.75, 1.0, 0.9999) == 0.0
    assert ema_decay(1001, 0.75, 1.0, 0.9999) == pytest.approx(1 - 1001**-0.75)
    assert ema_decay(10**9, 0.75, 1.0, 0.9999) == 0.9999


# ------------------------------------------------------------------------------------------
# Schedulers: C++ against diffusers
# ------------------------------------------------------------------------------------------


@pytest.mark.parametrize("schedule", ["squaredcos_cap_v2", "linear", "scaled_linear"])
def test_schedule_equals_diffusers(schedule):
    cfg = PolicyConfig(beta_schedule=schedule)
    ours = _core.NoiseSchedule(beta_schedule=schedule)
    np.testing.assert_allclose(
        ours.alphas_cumprod, cfg.noise_scheduler("ddpm").alphas_cumprod.numpy(), rtol=0, atol=1e-7
    )


@pytest.mark.parametrize("sampler,steps", [("ddpm", 100), ("ddpm", 20), ("ddim", 10), ("ddim", 7), ("ddim", 100)])
def test_scheduler_steps_equal_diffusers(sampler, steps):
    cfg = PolicyConfig()
    ref = cfg.noise_scheduler(sampler)
    ref.set_timesteps(steps)
    ours = _core.NoiseSchedule()
    assert ours.timesteps(steps) == [int(t) for t in ref.timesteps]
    rng = np.random.default_rng(steps)
    ts = list(ref.timesteps)
    worst = 0.0
    for i, t in enumerate(ts):
        x = rng.normal(size=(4, 10, 10)).astype(np.float32) * 1.5
        eps = rng.normal(size=(4, 10, 10)).astype(np.float32)
        g = torch.Generator().manual_seed(i)
        expected = ref.step(torch.from_numpy(eps), t, torch.from_numpy(x), generator=g).prev_sample.numpy()
        noise = torch.randn((4, 10, 10), generator=torch.Generator().manual_seed(i)).numpy()
        prev = int(ts[i + 1]) if i + 1 < len(ts) else -1
        got = ours.step(sampler, eps, int(t), prev, x, noise if sampler == "ddpm" else None)
        worst = max(worst, float(np.abs(got - expected).max()))
    assert worst <= 1e-6


# ------------------------------------------------------------------------------------------
# The C++ engine against PyTorch
# ------------------------------------------------------------------------------------------


@pytest.mark.parametrize("kind", ["kp", "dp"])
def test_denoiser_parity_on_trained_weights(trained, kind):
    path = trained[kind]
    policy, torch_policy = Policy(path), TorchPolicy(path)
    rng = np.random.default_rng(1)
    cfg = torch_policy.config
    x = rng.normal(size=(5, cfg.horizon, cfg.action_dim)).astype(np.float32)
    cond = rng.uniform(-1, 1, size=(5, cfg.n_obs_steps, cfg.cond_dim)).astype(np.float32)
    for t in (0, 1, 50, 99):
        with torch.no_grad():
            expected = torch_policy.model(torch.from_numpy(x), t, torch.from_numpy(cond)).numpy()
        scale = np.abs(expected).max()
        for reference in (False, True):
            got = policy.predict_noise(x, t, cond, reference=reference)
            assert np.abs(got - expected).max() <= 1e-4 * max(1.0, scale)


@pytest.mark.parametrize(
    "kind,sampler,steps", [("kp", "ddim", 10), ("kp", "ddpm", 100), ("dp", "ddim", 10), ("dp", "ddpm", 100)]
)
def test_full_chunk_parity_with_given_noise(trained, labelled, kind, sampler, steps):
    path = trained[kind]
    policy, torch_policy = Policy(path), TorchPolicy(path)
    data = load_policy_dataset(labelled[1])
    demo = data.base.demos[data.valid[0]]
    t = np.array([0, 40, 90])
    obs = demo.obs[np.clip(t[:, None] + np.array([-1, 0]), 0, None)]
    kp = demo.next_keypose[np.clip(t[:, None] + np.array([-1, 0]), 0, None)] if kind == "kp" else None
    noise = np.random.default_rng(2).normal(size=(3, 10, 10)).astype(np.float32)
    generator = torch.Generator().manual_seed(3)
    expected = torch_policy.sample_with_noise(obs, kp, noise, sampler, steps, generator=generator)
    step_noise = diffusers_step_noise(3, steps, noise.shape) if sampler == "ddpm" else None
    for reference in (False, True):
        got = policy.sample_with_noise(obs, kp, noise, step_noise, sampler, steps, reference=reference)
        np.testing.assert_allclose(got, expected, rtol=0, atol=1e-4)


def test_act_shapes_seeds_threads_and_checks(trained):
    kp = Policy(trained["kp"])
    obs = np.tile(np.linspace(0, 1, 23), (2, 1)) * 0.1
    keypose = np.full(11, 0.1)
    a = kp.act(obs, keypose, seed=4)
    assert a.shape == (8, 10) and np.isfinite(a).all()
    np.testing.assert_array_equal(a, kp.act(obs, keypose, seed=4))
    assert not np.array_equal(a, kp.act(obs, keypose, seed=5))
    batch = kp.act(np.stack([obs] * 6), np.stack([keypose] * 6), seed=4)
    assert batch.shape == (6, 8, 10)
    np.testing.assert_array_equal(batch[0], a)  # chunk 0's noise does not depend on the batch
    kp.threads = 2
    np.testing.assert_array_equal(kp.act(np.stack([obs] * 6), np.stack([keypose] * 6), seed=4), batch)
    assert kp.sample(obs, keypose).shape == (10, 10)
    assert kp.act(obs, keypose, sampler="ddpm", steps=100).shape == (8, 10)
    with pytest.raises(ValueError, match="needs a keypose"):
        kp.act(obs)
    with pytest.raises(ValueError, match="obs_history must have shape"):
        kp.act(obs[:1], keypose)
    with pytest.raises(ValueError, match="keypose must have shape"):
        kp.act(obs, np.zeros(7))
    with pytest.raises(ValueError, match="non-finite"):
        kp.act(obs * np.nan, keypose)
    with pytest.raises(ValueError, match="steps must be in"):
        kp.act(obs, keypose, steps=0)
    with pytest.raises(ValueError, match="sampler"):
        kp.act(obs, keypose, sampler="euler")
    dp = Policy(trained["dp"])
    assert dp.act(obs).shape == (8, 10)
    with pytest.raises(ValueError, match="takes no keypose"):
        dp.act(obs, keypose)


def test_weight_file_checks(trained, tmp_path):
    header, tensors = read_weight_file(trained["kp"])
    bad = dict(header)
    for key in ("tensors", "data_bytes", "data_crc32"):
        bad.pop(key)
    bad["scheduler"] = {**bad["scheduler"], "beta_schedule": "linear"}  # alphas_cumprod no longer fits
    write_weight_file(tmp_path / "bad.kpw", bad, tensors)
    with pytest.raises(WeightFileError, match="alphas_cumprod"):
        Policy(tmp_path / "bad.kpw")
    fewer = {k: v for k, v in tensors.items() if k != "head.bias"}
    good = {k: v for k, v in header.items() if k not in ("tensors", "data_bytes", "data_crc32")}
    write_weight_file(tmp_path / "fewer.kpw", good, fewer)
    with pytest.raises(WeightFileError, match="head.bias"):
        Policy(tmp_path / "fewer.kpw")
    with pytest.raises(WeightFileError, match="not a keypose-diffusion-policy"):
        write_weight_file(tmp_path / "other.kpw", {**good, "model": "keypose-consistency-predictor"}, tensors)
        Policy(tmp_path / "other.kpw")


# ------------------------------------------------------------------------------------------
# Training: resume, time limit
# ------------------------------------------------------------------------------------------


def test_observation_normalisers(labelled, tmp_path):
    from keypose.errors import DatasetError
    from keypose.policy.dataset import OBS_HALF_RANGE_FLOOR, OBS_NORMS

    data = {how: load_policy_dataset(labelled[1], obs_norm=how) for how in OBS_NORMS}
    obs = np.concatenate([data["minmax"].base.demos[n].obs for n in data["minmax"].train])
    low, high = obs.min(axis=0), obs.max(axis=0)
    np.testing.assert_allclose(data["minmax"].obs_norm.low, low)
    np.testing.assert_allclose(data["minmax"].obs_norm.high, high)
    # floor: every half range at least the floor about the same centre; wide channels unchanged
    floor = data["floor"].obs_norm
    assert np.all((floor.high - floor.low) / 2 >= OBS_HALF_RANGE_FLOOR - 1e-12)
    np.testing.assert_allclose((floor.high + floor.low) / 2, (high + low) / 2)
    wide = (high - low) / 2 >= OBS_HALF_RANGE_FLOOR
    assert wide.any() and not wide.all()
    np.testing.assert_allclose(floor.low[wide], low[wide])
    # global: diffusion_policy's x / max|x| on every channel
    part = data["global"].split("train", PolicyConfig(kind="dp"))
    np.testing.assert_allclose(part.obs, obs / np.abs(obs).max(), rtol=1e-5, atol=1e-6)
    for how in OBS_NORMS:
        normalised = data[how].split("train", PolicyConfig(kind="dp")).obs
        assert np.abs(normalised).max() <= 1 + 1e-5
    assert data["floor"].normalisers()["observation"] == floor.to_dict()  # what the weights store
    with pytest.raises(DatasetError, match="observation normaliser"):
        load_policy_dataset(labelled[1], obs_norm="zscore")
    with pytest.raises(KeyposeError, match="another observation normaliser"):
        train_policy(
            data["minmax"],
            tmp_path / "x.ckpt",
            model_config=PolicyConfig(kind="dp", **TINY),
            train_config=tiny_train(obs_norm="floor"),
            progress=False,
            log=lambda m: None,
        )


def test_bf16_autocast_trains_like_fp32(labelled, tmp_path):
    data = load_policy_dataset(labelled[1])
    cfg = PolicyConfig(kind="kp", **TINY)
    runs = {
        p: train_policy(
            data,
            tmp_path / f"{p}.ckpt",
            model_config=cfg,
            train_config=tiny_train(precision=p),
            progress=False,
            log=lambda m: None,
        )
        for p in ("fp32", "bf16")
    }
    assert runs["bf16"]["train_config"]["precision"] == "bf16"
    fp32, bf16 = ([h["valid_loss"] for h in runs[p]["history"]] for p in ("fp32", "bf16"))
    assert all(np.isfinite(bf16)) and bf16[-1] < bf16[0]
    assert abs(bf16[-1] - fp32[-1]) < 0.25 * fp32[-1]  # rounding, not another model
    for value in runs["bf16"]["ema"].values():
        assert value.dtype == torch.float32  # weights stay float32; only the arithmetic is bf16
    with pytest.raises(KeyposeError, match="precision"):
        tiny_train(precision="fp16")


def test_resume_continues_exactly(labelled, tmp_path):
    data = load_policy_dataset(labelled[1])
    cfg = PolicyConfig(kind="kp", **TINY)
    straight = train_policy(
        data,
        tmp_path / "a.ckpt",
        model_config=cfg,
        train_config=tiny_train(epochs=3),
        progress=False,
        log=lambda m: None,
    )
    train_policy(
        data,
        tmp_path / "b.ckpt",
        model_config=cfg,
        train_config=tiny_train(epochs=1),
        progress=False,
        log=lambda m: None,
    )
    # A run planned for 3 epochs, stopped after 1 by its time limit, then resumed.
    train_policy(
        data,
        tmp_path / "c.ckpt",
        model_config=cfg,
        train_config=tiny_train(epochs=3, max_minutes=1e-6),
        progress=False,
        log=lambda m: None,
    )
    first = load_policy_checkpoint(tmp_path / "c.ckpt")
    assert first["epoch"] == 1
    resumed = train_policy(
        data,
        tmp_path / "c.ckpt",
        train_config=tiny_train(epochs=3),
        resume=tmp_path / "c.ckpt",
        progress=False,
        log=lambda m: None,
    )
    assert resumed["epoch"] == 3
    for key in ("model", "ema"):
        for name, value in straight[key].items():
            assert torch.equal(value, resumed[key][name]), f"{key}.{name} differs after resume"
    assert [h["train_loss"] for h in straight["history"]] == [h["train_loss"] for h in resumed["history"]]
    with pytest.raises(KeyposeError, match="model configuration differs"):
        other = PolicyConfig(kind="kp", **{**TINY, "n_layer": 1})
        from keypose.policy.training import _check_resumed

        _check_resumed(first, data, other)


# ------------------------------------------------------------------------------------------
# Commands
# ------------------------------------------------------------------------------------------


def test_train_export_assess_commands(labelled, tmp_path, capsys, monkeypatch):
    _, labels = labelled
    from keypose.policy import config

    monkeypatch.setitem(
        config.PRESETS,
        "cpu",
        {"model": TINY, "train": {"epochs": 2, "lr": 1e-3, "warmup_steps": 5, "checkpoint_every": 1}},
    )
    ckpt = tmp_path / "kp.ckpt"
    assert (
        cli.main(
            [
                "train",
                "policy",
                str(labels),
                "--kind",
                "kp",
                "-o",
                str(ckpt),
                "--quiet",
                "--keep-epochs",
                "1,2",
                "--device",
                "cpu",
                "--batch-size",
                "64",
            ]
        )
        == 0
    )
    out = capsys.readouterr().out
    assert "trained kp policy: epoch 2/2" in out
    assert (tmp_path / "kp.kpw").is_file() and (tmp_path / "kp.e0001.kpw").is_file()
    assert Policy(tmp_path / "kp.e0002.kpw").header["training"]["epoch"] == 2
    # The training record beside the checkpoint: the loss curve, settings and weight hashes.
    import hashlib

    record = json.loads((tmp_path / "kp.json").read_text())
    assert [h["epoch"] for h in record["history"]] == [1, 2] and record["kind"] == "kp"
    assert record["train_config"]["keep_epochs"] == [1, 2] and record["machine"]["simd"]
    for name in ("kp.e0001.kpw", "kp.e0002.kpw", "kp.kpw"):
        assert record["weights"][name] == hashlib.sha256((tmp_path / name).read_bytes()).hexdigest()
    assert cli.main(["export", "policy", str(ckpt), "-o", str(tmp_path / "raw.kpw"), "--which", "model"]) == 0
    assert Policy(tmp_path / "raw.kpw").kind == "kp"
    report = tmp_path / "assess.json"
    assert (
        cli.main(
            [
                "assess",
                "policy",
                str(tmp_path / "kp.kpw"),
                str(labels),
                "--plot",
                str(tmp_path / "chunks.png"),
                "--json",
                str(report),
                "--quiet",
            ]
        )
        == 0
    )
    result = json.loads(report.read_text())
    assert result["kind"] == "kp" and result["states"] > 0 and result["overall"]["position_cm"] >= 0
    assert result["parity"]["ddim_max_abs"] < 1e-4 and result["parity"]["ddpm_max_abs"] < 1e-4
    assert (tmp_path / "chunks.png").stat().st_size > 1000
    # Resuming with the wrong kind is a clear error.
    capsys.readouterr()
    assert (
        cli.main(
            [
                "train",
                "policy",
                str(labels),
                "--kind",
                "dp",
                "-o",
                str(tmp_path / "dp.ckpt"),
                "--resume",
                str(ckpt),
                "--quiet",
            ]
        )
        != 0
    )
    assert "is a kp policy, not dp" in capsys.readouterr().err


def test_mode_keyposes_need_tight_and_separate_modes():
    from types import SimpleNamespace

    from keypose.policy.assess import _mode_keyposes, _pose_distance

    def keypose(x, yaw_deg):
        r = Rotation.from_euler("z", yaw_deg, degrees=True).as_matrix()
        return np.r_[x, 0.0, 0.9, r[:, 0], r[:, 1], 0.02, 0.02]

    rng = np.random.default_rng(0)
    demos, train = {}, []
    for i in range(30):
        mode = i % 3
        # stage 0 varies freely (a grasp), stage 1 is set by the mode
        kps = np.stack(
            [
                keypose(rng.uniform(-0.3, 0.3), rng.uniform(-180, 180)),
                keypose(0.1 * mode + rng.normal(0, 0.003), [0, 90, 90][mode] + rng.normal(0, 2)),
            ]
        )
        demos[f"demo_{i}"] = SimpleNamespace(keyposes=kps, attrs={"insertion_mode": mode})
        train.append(f"demo_{i}")
    data = SimpleNamespace(train=train, base=SimpleNamespace(demos=demos))
    assert _mode_keyposes(data, 0) is None
    chosen = _mode_keyposes(data, 1)
    assert sorted(chosen) == [0, 1, 2]
    assert abs(chosen[2][0] - 0.2) < 0.01
    assert _pose_distance(np.zeros(3), 0.0, np.array([0.05, 0, 0]), np.radians(20)) == pytest.approx(2.0)
