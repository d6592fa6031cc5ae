import warnings

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from equivreg.errors import InputError
from equivreg.models import EncoderConfig, EquivRegModel, LocalConfig, UntrainedModelWarning, VNLocalDescriptor, load_checkpoint, load_model, save_checkpoint
from equivreg.nn import assert_equivariant
from equivreg.registration import register
from equivreg.registration.pipeline import learned_describer

F64 = torch.float64
SMALL = LocalConfig(channels=8, dim=6, k=6, radius=0.6)


def cloud(n=80, seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.randn(2, n, 3, generator=g, dtype=F64) * torch.tensor([1.0, 0.6, 0.3], dtype=F64)


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_local_descriptors_are_rotation_invariant(dtype):
    net = VNLocalDescriptor(SMALL).to(dtype).eval()
    assert_equivariant(net, cloud(), in_vector_dim=-1, out_vector_dim=None, dtype=dtype)


def test_local_descriptors_ignore_translation_and_point_order_and_are_unit():
    net = VNLocalDescriptor(SMALL).to(F64).eval()
    p = cloud()
    d = net(p)
    perm = torch.randperm(p.shape[1], generator=torch.Generator().manual_seed(1))
    assert d.shape == (2, 80, 6)
    assert torch.allclose(d.norm(dim=-1), torch.ones(2, 80, dtype=F64))
    assert torch.allclose(net(p + torch.tensor([3.0, -1.0, 2.0], dtype=F64)), d, atol=1e-9)
    assert torch.allclose(net(p[:, perm]), d[:, perm], atol=1e-9)


def test_local_descriptors_see_a_neighbourhood_not_the_whole_cloud():
    # cutting away points far from a point (beyond the context ball and its neighbours' reach) leaves its descriptor
    net = VNLocalDescriptor(SMALL).to(F64).eval()
    p = torch.randn(1, 400, 3, generator=torch.Generator().manual_seed(2), dtype=F64) * 2.0
    keep = p[0, :, 0] < 0.5
    near = torch.nonzero(p[0, keep, 0] < -2.5).squeeze(1)  # kept points far from the cut
    assert len(near) > 5
    full, cut = net(p)[0, keep][near], net(p[:, keep])[0, near]
    assert torch.allclose(full, cut, atol=1e-9)


def test_bad_local_configs_are_refused():
    with pytest.raises(ValueError, match="positive"):
        LocalConfig(k=0)
    with pytest.raises(ValueError, match="unknown"):
        LocalConfig.from_dict({"channels": 8, "width": 3})
    with pytest.raises(ValueError, match="more than k"):
        VNLocalDescriptor(SMALL)(torch.randn(1, 5, 3))


def test_a_model_with_descriptors_round_trips_and_init_models_have_them(tmp_path):
    model = EquivRegModel(EncoderConfig(hidden=8, c_dim=4, k=6), local=SMALL, trained=True)
    save_checkpoint(model, tmp_path / "m.pt")
    back = load_checkpoint(tmp_path / "m.pt")
    p = cloud().float()
    assert back.local_config == SMALL and torch.equal(back.describe(p), model.describe(p))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UntrainedModelWarning)
        assert load_model("init:tiny").local_config == LocalConfig()
    with pytest.raises(ValueError, match="no local descriptor"):
        EquivRegModel(EncoderConfig(hidden=8, c_dim=4, k=6)).describe(p)


def test_the_describer_gives_a_moved_cloud_the_same_descriptors():
    model = EquivRegModel(EncoderConfig(hidden=8, c_dim=4, k=6), local=SMALL).to(F64).eval()
    rng = np.random.default_rng(0)
    source = rng.normal(size=(120, 3)) * [1.0, 0.6, 0.3]
    R = Rotation.from_rotvec([0.4, -2.0, 1.1]).as_matrix()
    d_s, d_t = learned_describer(model, F64)(source, source @ R.T + 5.0)
    assert d_s.shape == (120, 6) and np.allclose(d_s, d_t, atol=1e-9)


def test_learned_descriptors_need_a_model_that_has_them():
    model = EquivRegModel(EncoderConfig(hidden=8, c_dim=4, k=6))
    p = np.random.default_rng(0).normal(size=(100, 3))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with pytest.raises(InputError, match="no local descriptor network"):
            register(p, p, model=model, descriptors="learned")
        assert register(p, p, model=model, descriptors="auto").fitness == 1.0
