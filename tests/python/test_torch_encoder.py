"""snerl.torch.MultiViewEncoder: a pretraining checkpoint in PyTorch gives the Rust encoder's
z (to 1e-5), trains under a PyTorch optimiser, freezes, and refuses what it cannot load."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")
_snerl = pytest.importorskip("snerl._snerl")

from snerl.torch import MultiViewEncoder  # noqa: E402


def _inputs(b=3, v=3, size=32, seed=0):
    rng = np.random.default_rng(seed)
    images = rng.integers(0, 256, (b, v, size, size, 3), dtype=np.uint8)
    poses = rng.normal(size=(b, v, 4, 4)).astype(np.float32)
    return images, poses


def test_the_torch_encoder_equals_the_rust_encoder(pretrained):
    ours = _snerl.PixelEncoder.load(str(pretrained))
    enc = MultiViewEncoder.from_checkpoint(pretrained)
    assert enc.latent_dim == ours.latent_dim == 16
    images, poses = _inputs()
    z_rust = ours.encode(images, poses)
    with torch.no_grad():
        z_torch = enc(torch.from_numpy(images), torch.from_numpy(poses)).numpy()
    np.testing.assert_allclose(z_torch, z_rust, atol=1e-5, rtol=0)
    assert not np.allclose(z_torch[0], z_torch[1])
    names = {k for k in enc.state_dict()}
    assert {"convs.0.weight", "fc.weight", "mlp1.weight", "mlp2.weight", "ln.weight"} <= names


def test_it_trains_under_a_torch_optimiser_and_freezes(pretrained):
    enc = MultiViewEncoder.from_checkpoint(pretrained)
    images, poses = (torch.from_numpy(a) for a in _inputs(b=2, seed=1))
    opt = torch.optim.Adam(enc.parameters(), lr=1e-3)
    before = enc.convs[0].weight.detach().clone()
    loss = enc(images, poses).pow(2).sum()
    loss.backward()
    opt.step()
    assert not torch.equal(before, enc.convs[0].weight)
    enc.freeze()
    assert not any(p.requires_grad for p in enc.parameters()) and not enc.training


def test_bad_input_is_refused_naming_what(pretrained, tmp_path):
    enc = MultiViewEncoder.from_checkpoint(pretrained)
    images, poses = (torch.from_numpy(a) for a in _inputs(b=1))
    with pytest.raises(ValueError, match=r"expected \[B, V, 32, 32, 3\]"):
        enc(images[:, :, :16], poses)
    with pytest.raises(ValueError, match="cam_to_world"):
        enc(images, poses[:, :2])
    bad = tmp_path / "x.safetensors"
    bad.write_bytes(b"nope")
    with pytest.raises(ValueError, match="x.safetensors"):
        MultiViewEncoder.from_checkpoint(bad)
