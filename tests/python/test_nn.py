"""The C++ inference engine against the PyTorch model on the same weights (random weights here;
trained ones in test_predictor.py), the weight file's writer and reader, and bad input."""

from __future__ import annotations

import json
import os
import struct
import zlib
from pathlib import Path

import numpy as np
import pytest
import torch

from keypose import KeyposeError, _core
from keypose.nn.weights import MAGIC, read_weight_file, write_weight_file
from keypose.predictor import MinMax, Predictor, TorchPredictor, WeightFileError, export_predictor
from keypose.predictor.model import KeyposeConsistencyModel, PredictorConfig

TOL = 1e-5


def random_model(seed: int, **config) -> KeyposeConsistencyModel:
    torch.manual_seed(seed)
    model = KeyposeConsistencyModel(PredictorConfig(**config))
    with torch.no_grad():  # move away from the initialisation so every tensor matters
        for p in model.parameters():
            p.add_(0.05 * torch.randn_like(p))
    return model.eval()


def norms(rng) -> tuple[MinMax, MinMax]:
    obs_low = rng.uniform(-1.0, 0.0, 23)
    obs_high = obs_low + rng.uniform(0.01, 2.0, 23)
    obs_high[5] = obs_low[5]  # a constant channel: guarded
    kp_low = rng.uniform(-0.5, 0.5, 11)
    return MinMax(obs_low, obs_high, 1e-4), MinMax(kp_low, kp_low + rng.uniform(0.05, 1.0, 11))


@pytest.fixture(scope="module")
def weights(tmp_path_factory) -> Path:
    rng = np.random.default_rng(0)
    obs_norm, kp_norm = norms(rng)
    path = tmp_path_factory.mktemp("nn") / "random.kpw"
    return export_predictor(random_model(0, num_stages=4), path, obs_norm, kp_norm, {"note": "random"})


def test_default_model_has_about_0_37_m_parameters():
    n = KeyposeConsistencyModel(PredictorConfig()).num_parameters()
    assert 340_000 < n < 400_000


def observations(rng, n: int) -> np.ndarray:
    return rng.uniform(-1.0, 2.0, (n, 23))


def test_cpp_matches_pytorch_on_random_weights(weights):
    cpp, ref = Predictor(weights), TorchPredictor(weights)
    assert cpp.parameters == ref.model.num_parameters()
    rng = np.random.default_rng(1)
    obs = observations(rng, 5)
    z = rng.standard_normal((5, 24, 11)).astype(np.float32)
    eps = rng.standard_normal((5, 24, 11)).astype(np.float32)
    a, b = cpp.sample_with_noise(obs, z, eps), ref.sample_with_noise(obs, z, eps)
    for key in ("keyposes", "keyposes_normalised", "confidence", "stage_probs"):
        assert np.abs(getattr(a, key) - getattr(b, key)).max() <= TOL, key
    # Logits grow large once trained (float32 ulp 8e-6 at 64): compared relative to their size.
    assert (np.abs(a.stage_logits - b.stage_logits) / np.maximum(1.0, np.abs(b.stage_logits))).max() <= TOL
    assert (a.stage == b.stage).all()
    assert (a.confidence <= 0).all()
    # The consistency function itself at several noise levels, including the boundary.
    x = rng.standard_normal((5, 7, 11)).astype(np.float32)
    obs_n = torch.from_numpy(ref.obs_norm.normalise(obs).astype(np.float32))
    for sigma in (0.002, 0.05, 0.2, 1.0, 10.0, 80.0):
        with torch.no_grad():
            expected = ref.model(torch.from_numpy(x), torch.full((5,), sigma), obs_n).numpy()
        assert np.abs(cpp.denoise(obs, x, sigma) - expected).max() <= TOL, sigma
    np.testing.assert_allclose(cpp.denoise(obs, x, 0.002), x, atol=1e-6)  # f(x, sigma_min) = x
    with torch.no_grad():
        logits = ref.model.stage_logits(ref.model.encode(obs_n)).numpy()
    assert np.abs(cpp.stage_logits(obs) - logits).max() <= TOL


def test_fast_kernels_match_the_reference_path(weights):
    cpp = Predictor(weights)
    obs = observations(np.random.default_rng(2), 3)
    fast, slow = cpp.sample(obs, 24, seed=5), cpp.sample(obs, 24, seed=5, reference=True)
    assert np.abs(fast.keyposes_normalised - slow.keyposes_normalised).max() <= TOL
    assert np.abs(fast.confidence - slow.confidence).max() <= TOL
    assert _core.nn_simd_level() in ("avx512", "avx2", "baseline", "portable")


def test_sampling_is_reproducible_and_batched_rows_are_independent(weights):
    cpp = Predictor(weights)
    obs = observations(np.random.default_rng(3), 4)
    a, b = cpp.sample(obs, 24, seed=9), cpp.sample(obs, 24, seed=9)
    np.testing.assert_array_equal(a.keyposes, b.keyposes)
    assert np.abs(cpp.sample(obs, 24, seed=10).keyposes - a.keyposes).max() > 1e-3
    cpp.threads = 1
    np.testing.assert_array_equal(cpp.sample(obs, 24, seed=9).keyposes, a.keyposes)
    single = cpp.sample(obs[0], 24, seed=9)  # (23,) is a batch of one
    assert single.keyposes.shape == (1, 24, 11)
    np.testing.assert_array_equal(single.keyposes[0], a.keyposes[0])
    assert a.stage_probs.shape == (4, 4) and np.allclose(a.stage_probs.sum(-1), 1.0)
    assert cpp.sample(obs, 3).keyposes.shape == (4, 3, 11)
    assert a.most_confident().shape == (4, 11)
    q = a.quats()
    assert q.shape == (4, 24, 4) and np.allclose(np.linalg.norm(q, axis=-1), 1.0)


def test_denormalised_candidates_follow_the_stored_keypose_statistics(weights):
    cpp = Predictor(weights)
    kp = MinMax.from_dict(cpp.header["normaliser"]["keypose"])
    out = cpp.sample(observations(np.random.default_rng(4), 2), 24)
    np.testing.assert_allclose(out.keyposes, kp.denormalise(out.keyposes_normalised), atol=1e-5)


def test_header_records_architecture_normaliser_and_training(weights):
    header, tensors = read_weight_file(weights)
    assert header["format"] == "keypose-weights" and header["model"] == "keypose-consistency-predictor"
    assert header["architecture"]["num_stages"] == 4
    assert len(header["normaliser"]["observation"]["low"]) == 23
    assert header["training"]["note"] == "random" and "commit" in header["training"]
    assert header["observation_keys"][0] == ["object", 14]
    assert all(a.dtype == np.float32 for a in tensors.values())
    assert set(tensors) == {t["name"] for t in header["tensors"]}
    assert all(t["offset"] % 64 == 0 for t in header["tensors"])
    raw = weights.read_bytes()
    assert raw[:8] == MAGIC and struct.unpack("<I", raw[8:12])[0] == 2


def test_bad_input_is_a_clear_error(weights):
    cpp = Predictor(weights)
    obs = observations(np.random.default_rng(5), 2)
    with pytest.raises(ValueError, match=r"obs must have shape \(B, 23\), got \(2, 22\)"):
        cpp.sample(obs[:, :22])
    bad = obs.copy()
    bad[1, 4] = np.nan
    with pytest.raises(ValueError, match="observation 1, column 4 is not finite"):
        cpp.sample(bad)
    with pytest.raises(ValueError, match="candidates must be at least 1"):
        cpp.sample(obs, 0)
    with pytest.raises(ValueError, match="z must have shape"):
        cpp.sample_with_noise(obs, np.zeros((2, 24, 10)), np.zeros((2, 24, 11)))
    with pytest.raises(ValueError, match="sigma must be finite"):
        cpp.denoise(obs, np.zeros((2, 3, 11)), 0.0)


def _rewrite(source: Path, target: Path, edit) -> Path:
    raw = bytearray(source.read_bytes())
    target.write_bytes(bytes(edit(raw)))
    return target


def test_corrupt_weight_files_are_refused_with_the_reason(weights, tmp_path):
    def magic(raw):
        raw[:8] = b"NOTKPWTS"
        return raw

    def version(raw):
        raw[8:12] = struct.pack("<I", 7)
        return raw

    def flip(raw):
        raw[-3] ^= 0xFF
        return raw

    cases = {
        "magic": (magic, "wrong magic"),
        "version": (version, "weight format version 7, this keypose reads versions 1 and 2"),
        "truncated": (lambda raw: raw[:-100], "truncated"),
        "longer": (lambda raw: raw + b"\0" * 8, "size mismatch"),
        "checksum": (flip, "checksum mismatch"),
        "empty": (lambda raw: b"", "wrong magic"),
        "header": (lambda raw: raw[:40], "truncated or corrupt"),
        # An edit of the header that keeps its length (a changed normaliser value, say).
        "edited header": (
            lambda raw: raw.replace(b'"float32"', b'"float33"', 1),
            "the header is corrupt or was edited",
        ),
    }
    for name, (edit, message) in cases.items():
        path = _rewrite(weights, tmp_path / f"{name}.kpw", edit)
        with pytest.raises(WeightFileError, match=message) as info:
            Predictor(path)
        assert str(path) in str(info.value)
        assert isinstance(info.value, KeyposeError)
        with pytest.raises(WeightFileError, match=message):
            read_weight_file(path)
    with pytest.raises(WeightFileError, match="cannot open"):
        Predictor(tmp_path / "missing.kpw")


def test_weights_that_do_not_fit_the_architecture_are_refused(weights, tmp_path):
    header, tensors = read_weight_file(weights)
    for key in ("tensors", "data_bytes", "data_crc32", "format"):
        header.pop(key)
    wrong = json.loads(json.dumps(header))
    wrong["architecture"]["hidden_dim"] = 128
    write_weight_file(tmp_path / "wrong.kpw", wrong, tensors)
    with pytest.raises(WeightFileError, match=r"tensor 'in_proj.weight' has shape \(256, 11\), the architecture"):
        Predictor(tmp_path / "wrong.kpw")
    extra = dict(tensors, stray=np.zeros(3, np.float32))
    write_weight_file(tmp_path / "extra.kpw", header, extra)
    with pytest.raises(WeightFileError, match="not used by the architecture in the header: stray"):
        Predictor(tmp_path / "extra.kpw")
    missing = {k: v for k, v in tensors.items() if k != "out_proj.bias"}
    write_weight_file(tmp_path / "missing.kpw", header, missing)
    with pytest.raises(WeightFileError, match="missing tensor 'out_proj.bias'"):
        Predictor(tmp_path / "missing.kpw")
    for key, value in (("fourier_max_freq", -1.0), ("layer_norm_eps", 0.0)):
        bad = json.loads(json.dumps(header))
        bad["architecture"][key] = value
        write_weight_file(tmp_path / f"{key}.kpw", bad, tensors)
        with pytest.raises(WeightFileError, match=f"architecture.{key} must be a positive number"):
            Predictor(tmp_path / f"{key}.kpw")
    other = dict(header, model="kp-dp-transformer")
    write_weight_file(tmp_path / "other.kpw", other, tensors)
    with pytest.raises(WeightFileError, match="not a keypose-consistency-predictor"):
        Predictor(tmp_path / "other.kpw")


def test_writer_is_atomic_and_refuses_non_finite_tensors(weights, tmp_path):
    target = tmp_path / "w.kpw"
    target.write_bytes(weights.read_bytes())
    with pytest.raises(WeightFileError, match="non-finite"):
        write_weight_file(target, {"model": "x"}, {"a": np.array([1.0, np.nan], np.float32)})
    assert target.read_bytes() == weights.read_bytes()
    assert [p.name for p in tmp_path.iterdir()] == ["w.kpw"]  # no temporary left behind
    write_weight_file(target, {"model": "x"}, {"a": np.ones(2, np.float32)})
    mask = os.umask(0)
    os.umask(mask)
    assert target.stat().st_mode & 0o777 == 0o666 & ~mask  # not mkstemp's 0600
    with pytest.raises(ValueError, match="filled in by the writer"):
        write_weight_file(target, {"tensors": []}, {})


def test_reader_checks_the_crc_of_the_header_and_the_data_section(weights):
    """The layout of docs/predictor.md, read here byte by byte (independently of the C++)."""
    raw = weights.read_bytes()
    header_len, header_crc = struct.unpack("<QI", raw[12:24])
    header_text = raw[24 : 24 + header_len]
    assert zlib.crc32(header_text) == header_crc
    header = json.loads(header_text)
    offset = (24 + header_len + 63) // 64 * 64
    assert zlib.crc32(raw[offset:]) == header["data_crc32"]
    assert len(raw) - offset == header["data_bytes"]


def test_kernel_micro_benchmarks_report_positive_throughput():
    assert _core.nn_fma_peak_gflops(0.01) > 0
    assert _core.nn_linear_gflops(24, 64, 64, 0.01) > 0
    with pytest.raises(ValueError):
        _core.nn_linear_gflops(0, 1, 1)
