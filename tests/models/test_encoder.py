import warnings

import pytest
import torch

from equivreg.errors import CheckpointError
from equivreg.models import (
    ENCODER_PRESETS,
    EncoderConfig,
    EquivRegModel,
    UntrainedModelWarning,
    VNResnetPointnet,
    available_weights,
    load_checkpoint,
    load_model,
    save_checkpoint,
)
from equivreg.nn import assert_equivariant

F64 = torch.float64
TINY = dict(hidden=12, c_dim=6, k=8)


def cloud(b=2, n=96, seed=0):
    g = torch.Generator().manual_seed(seed)
    p = torch.randn(b, n, 3, generator=g, dtype=F64) * torch.tensor([1.0, 0.6, 0.3], dtype=F64)
    return p - p.mean(dim=1, keepdim=True)


CONFIGS = {
    "knn-mean": EncoderConfig(**TINY),
    "knn-max": EncoderConfig(**TINY, pooling="max"),
    "ball": EncoderConfig(**TINY, radius=0.9),
    "kernel": EncoderConfig(**TINY, radius=0.9, ball="kernel"),
    "zero-init": EncoderConfig(**TINY, zero_init_residual=True),
}


@pytest.mark.parametrize("name", sorted(CONFIGS))
@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_encoder_equivariance(name, dtype):
    enc = VNResnetPointnet(CONFIGS[name]).eval()
    assert_equivariant(enc, cloud(), in_vector_dim=-1, out_vector_dim=-1, dtype=dtype)


@pytest.mark.parametrize("name", ["knn-mean", "knn-max", "kernel"])
def test_encoder_permutation_invariance(name):
    enc = VNResnetPointnet(CONFIGS[name]).to(F64).eval()
    p = cloud()
    perm = torch.randperm(p.shape[1])
    with torch.no_grad():
        assert torch.allclose(enc(p[:, perm]), enc(p), rtol=1e-10, atol=1e-14)


def test_encoder_output_shape_and_shape_errors():
    enc = VNResnetPointnet(EncoderConfig(**TINY)).to(F64)
    assert enc(cloud()).shape == (2, 6, 3)
    with pytest.raises(ValueError, match=r"\[B, N, 3\]"):
        enc(torch.zeros(2, 10, 2, dtype=F64))
    with pytest.raises(ValueError, match="more than k=8"):
        enc(cloud(n=8))


def test_encoder_features_batch_independently():
    enc = VNResnetPointnet(EncoderConfig(**TINY)).to(F64).eval()
    p = cloud(b=3)
    with torch.no_grad():
        together = enc(p)
        alone = torch.cat([enc(p[i : i + 1]) for i in range(3)])
    assert torch.allclose(together, alone, atol=1e-12)


def test_presets_and_config_round_trip():
    assert ENCODER_PRESETS["paper"].hidden == 342 and ENCODER_PRESETS["paper"].c_dim == 171
    assert ENCODER_PRESETS["paper-c342"].c_dim == 342
    for cfg in ENCODER_PRESETS.values():
        assert EncoderConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(ValueError, match="unknown encoder config keys"):
        EncoderConfig.from_dict({"hidden": 4, "width": 3})
    with pytest.raises(ValueError, match="pooling"):
        EncoderConfig(pooling="sum")
    with pytest.raises(ValueError, match="radius"):
        EncoderConfig(radius=-1.0)
    with pytest.raises(ValueError, match="ball"):
        EncoderConfig(radius=0.5, ball="gauss")
    # weights do not depend on the neighbourhood; they do on the widths
    assert ENCODER_PRESETS["tiny"].same_weights(ENCODER_PRESETS["tiny-kernel"])
    assert not ENCODER_PRESETS["tiny"].same_weights(ENCODER_PRESETS["small"])


def test_model_aligns_rotated_features():
    model = EquivRegModel(EncoderConfig(**TINY)).to(F64).eval()
    p = cloud(b=1)
    R = torch.linalg.qr(torch.randn(3, 3, dtype=F64))[0]
    R = R * torch.det(R)  # a proper rotation
    with torch.no_grad():
        est = model(p, p @ R.T)
    assert torch.allclose(est.rotation[0], R, atol=1e-9)


def test_checkpoint_round_trip(tmp_path):
    model = EquivRegModel(EncoderConfig(**TINY), name="mine", trained=True)
    path = tmp_path / "sub" / "m.pt"
    save_checkpoint(model, path, step=7)
    loaded = load_checkpoint(path)
    assert loaded.name == "mine" and loaded.trained and loaded.encoder_config == model.encoder_config
    for a, b in zip(model.state_dict().values(), loaded.state_dict().values()):
        assert torch.equal(a, b)
    assert torch.load(path, weights_only=True)["step"] == 7
    assert sorted(p.name for p in path.parent.iterdir()) == ["m.pt"]  # atomic write leaves no temporary file
    assert load_model(path).name == "mine"


def test_bad_checkpoints_raise_clear_errors(tmp_path):
    with pytest.raises(CheckpointError, match="no such weights file"):
        load_checkpoint(tmp_path / "missing.pt")
    corrupt = tmp_path / "corrupt.pt"
    corrupt.write_bytes(b"not a checkpoint at all")
    with pytest.raises(CheckpointError, match="not a readable checkpoint"):
        load_checkpoint(corrupt)
    foreign = tmp_path / "foreign.pt"
    torch.save({"weights": torch.zeros(3)}, foreign)
    with pytest.raises(CheckpointError, match="not an equivreg checkpoint"):
        load_checkpoint(foreign)
    model = EquivRegModel(EncoderConfig(**TINY), trained=True)
    save_checkpoint(model, tmp_path / "ok.pt")
    payload = torch.load(tmp_path / "ok.pt", weights_only=True)
    payload["encoder"]["hidden"] = 20  # weights no longer fit the config
    torch.save(payload, tmp_path / "mismatch.pt")
    with pytest.raises(CheckpointError, match=r"incompatible checkpoint .*weights of another shape \(first: ") as info:
        load_checkpoint(tmp_path / "mismatch.pt")
    assert "\n" not in str(info.value)  # one line that says what differs, not torch's first line
    payload["version"] = 99
    torch.save(payload, tmp_path / "future.pt")
    with pytest.raises(CheckpointError, match="version 99"):
        load_checkpoint(tmp_path / "future.pt")


def test_a_failed_save_keeps_the_old_checkpoint(tmp_path, monkeypatch):
    path = tmp_path / "m.pt"
    save_checkpoint(EquivRegModel(EncoderConfig(**TINY), name="old"), path)

    def killed(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(torch, "save", killed)
    with pytest.raises(KeyboardInterrupt):
        save_checkpoint(EquivRegModel(EncoderConfig(**TINY), name="new"), path)
    monkeypatch.undo()
    assert load_checkpoint(path).name == "old" and sorted(p.name for p in tmp_path.iterdir()) == ["m.pt"]


def test_non_finite_weights_are_refused(tmp_path):
    model = EquivRegModel(EncoderConfig(**TINY), trained=True)
    with torch.no_grad():
        model.encoder.fc_c.weight[0, 0] = float("inf")
    save_checkpoint(model, tmp_path / "inf.pt")
    with pytest.raises(CheckpointError, match=f"^{tmp_path / 'inf.pt'}: weight encoder.fc_c.weight holds NaN or Inf"):
        load_model(tmp_path / "inf.pt")


def test_checkpoint_cannot_run_code(tmp_path):
    class Evil:
        def __reduce__(self):
            return (print, ("pwned",))

    path = tmp_path / "evil.pt"
    torch.save({"format": "equivreg-model", "x": Evil()}, path)
    with pytest.raises(CheckpointError, match="not a readable checkpoint"):
        load_checkpoint(path)


def test_load_model_names_and_untrained_warning():
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        model = load_model("init:tiny")
    assert any(issubclass(w.category, UntrainedModelWarning) for w in caught)
    assert not model.training and model.encoder_config == ENCODER_PRESETS["tiny"]
    again = load_model("init:tiny")
    for a, b in zip(model.state_dict().values(), again.state_dict().values()):
        assert torch.equal(a, b)  # the seeded initialisation is deterministic
    assert load_model(None).name == load_model("default").name
    assert "default" in available_weights() and "init:small" in available_weights()
    with pytest.raises(CheckpointError, match="unknown preset"):
        load_model("init:huge")
    with pytest.raises(CheckpointError, match="unknown weights"):
        load_model("nonsense")


def test_shipped_kernel_weights_use_their_neighbourhoods_and_stay_equivariant():
    model = load_model("tiny-kernel")
    assert model.trained and model.encoder_config.ball == "kernel" and model.encoder.edge.ball == "kernel"
    assert model.encoder_config.same_weights(ENCODER_PRESETS["tiny"])
    enc = model.encoder.to(F64).eval()
    assert_equivariant(enc, cloud(n=64), in_vector_dim=-1, out_vector_dim=-1, dtype=F64)
    p = cloud(n=64)
    with torch.no_grad():  # order-free, unlike random ball sampling
        assert torch.allclose(enc(p[:, torch.randperm(64)]), enc(p), rtol=1e-10, atol=1e-14)
