"""snerl.torchrl.SNeRLTransform: a SNeRL encoder in a TorchRL environment (GymWrapper on the
registered gymnasium task), its observation spec, TorchRL's own frame stacking, z equal to
the encoder's on the raw observation, frozen or trainable, and on a replay batch."""

from __future__ import annotations

import json

import gymnasium
import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("torchrl")

import snerl.envs  # noqa: E402, F401
from torchrl.envs import CatFrames, Compose, GymWrapper, TransformedEnv  # noqa: E402
from torchrl.envs.utils import check_env_specs  # noqa: E402

from snerl.torch import MultiViewEncoder  # noqa: E402
from snerl.torch.encoder import EncoderConfig  # noqa: E402
from snerl.torchrl import SNeRLTransform  # noqa: E402

SMALL = EncoderConfig(image_size=(32, 32), filters=8, feature_dim=16, mid_dim=16, latent_dim=16)


def _env(transform):
    return TransformedEnv(GymWrapper(gymnasium.make("snerl/window-open-v0", image_size=32)), transform)


def test_the_transform_writes_z_and_declares_it():
    torch.manual_seed(0)
    enc = MultiViewEncoder(SMALL)
    env = _env(Compose(SNeRLTransform(enc), CatFrames(N=2, dim=-1, in_keys=["z"])))
    check_env_specs(env)
    spec = env.observation_spec
    assert spec["z"].shape == torch.Size([32]) and "rgb" not in spec.keys() and "cam_to_world" not in spec.keys()
    td = env.rollout(4)
    z = td["next", "z"]
    assert z.shape == (4, 32)
    # TorchRL's stack: each step holds the previous frame's z then its own.
    torch.testing.assert_close(z[1:, :16], z[:-1, 16:])


def test_z_is_the_encoders_on_the_raw_observation_and_batches():
    enc = MultiViewEncoder(SMALL)
    raw = GymWrapper(gymnasium.make("snerl/window-open-v0", image_size=32))
    td = raw.rollout(3)
    with torch.no_grad():
        want = enc(td["next", "rgb"], td["next", "cam_to_world"])
    out = SNeRLTransform(enc, del_keys=False)(td["next"].clone())
    torch.testing.assert_close(out["z"], want)
    assert "rgb" in out.keys()
    # Any leading dimensions: a [2, 3] batch of frames, as from a replay buffer of trajectories.
    batch = td["next"].clone().unsqueeze(0).expand(2, 3).clone()
    assert SNeRLTransform(enc)(batch)["z"].shape == (2, 3, 16)


def test_frozen_by_default_trainable_on_request():
    frozen = SNeRLTransform(MultiViewEncoder(SMALL))
    assert not any(p.requires_grad for p in frozen.encoder.parameters())
    live = SNeRLTransform(MultiViewEncoder(SMALL), requires_grad=True)
    td = GymWrapper(gymnasium.make("snerl/window-open-v0", image_size=32)).rollout(2)["next"]
    live(td)["z"].pow(2).sum().backward()
    assert all(p.grad is not None for p in live.encoder.parameters())
    with pytest.raises(ValueError, match="in_keys"):
        SNeRLTransform(MultiViewEncoder(SMALL), in_keys=["rgb"])
    np.testing.assert_equal(frozen.encoder.latent_dim, 16)


@pytest.mark.parametrize("observation", ["state", "z"])
def test_the_torchrl_sac_recipe_trains_resumes_and_draws_the_comparison(recipe, pretrained, tmp_path, observation):
    """recipes/torchrl_sac.py at toy sizes: TorchRL's SACLoss on the state or on the frozen
    SNeRL z, stopped and resumed from its checkpoint, then the side-by-side figure."""
    mod = recipe("torchrl_sac")
    out = tmp_path / observation
    small = ["--out", str(out), "--observation", observation, "--encoder", str(pretrained), "--image-size", "32",
             "--action-repeat", "50", "--eval-every", "20", "--eval-episodes", "1", "--log-every", "10",
             "--checkpoint-every", "10", "--hidden", "16", "--batch-size", "8", "--initial-random-steps", "10"]
    assert mod.main(small + ["--steps", "20"]) == 0
    assert (out / "checkpoint.pt").exists() and (out / "curve.png").exists()
    assert mod.main(small + ["--steps", "40"]) == 0
    lines = [json.loads(l) for l in open(out / "log.jsonl")]
    evals = [l["step"] for l in lines if l["type"] == "eval"]
    assert evals == [0, 20, 40], lines
    train = [l for l in lines if l["type"] == "train" and "critic_loss" in l]
    assert train and all(np.isfinite(l["critic_loss"]) and l["alpha"] > 0 for l in train), train
    figure = tmp_path / "cmp.png"
    assert mod.main(small + ["--stage", "figure", "--compare", str(out / "log.jsonl"), "--figure", str(figure)]) == 0
    assert figure.stat().st_size > 0


def test_a_dataset_is_a_memory_mapped_replay_buffer_of_transitions(tmp_path):
    from snerl.collect import collect
    from snerl.store.dataset import Dataset
    from snerl.torchrl import dataset_replay_buffer

    root = tmp_path / "ds"
    collect("window-open", root, episodes=2, steps=4, policy="random", seed=1, image_size=16, progress=False)
    rb = dataset_replay_buffer(root, batch_size=5)
    assert len(rb) == 2 * 3  # each episode's last scene starts no transition
    assert all(isinstance(a, np.memmap) for a in rb.storage.episodes[1].values())
    ds = Dataset(root)
    ep = ds.episode(1)
    t = rb.storage.get([3 + 1])  # episode 1, scene 1
    np.testing.assert_array_equal(t["rgb"][0].numpy(), ep["rgb"][1])
    np.testing.assert_array_equal(t["next", "rgb"][0].numpy(), ep["rgb"][2])
    np.testing.assert_array_equal(t["next", "state"][0].numpy(), ep["state"][2])
    assert t["action"][0].tolist() == ep["action"][1].tolist() and float(t["next", "reward"]) == ep["reward"][1]
    flags = rb.storage.get(list(range(6)))
    assert flags["next", "truncated"].flatten().tolist() == [False, False, True] * 2
    assert not flags["next", "terminated"].any() and (flags["next", "done"] == flags["next", "truncated"]).all()
    batch = rb.sample()
    assert batch.batch_size == (5,) and batch["rgb"].dtype == torch.uint8 and batch["next", "rgb"].shape == (5, 3, 16, 16, 3)
    with pytest.raises(RuntimeError, match="read-only"):
        rb.extend(batch)
    # A frozen SNeRL encoder on the sampled batch, as a replay-buffer transform.
    enc = MultiViewEncoder(EncoderConfig(image_size=(16, 16), filters=8, feature_dim=16, mid_dim=16, latent_dim=16))
    encoded = dataset_replay_buffer(root, batch_size=4, transform=SNeRLTransform(enc, del_keys=False)).sample()
    assert encoded["z"].shape == (4, 16)


def test_a_truncated_shard_is_refused_naming_it(tmp_path):
    from snerl.collect import collect
    from snerl.errors import DatasetError
    from snerl.torchrl import dataset_replay_buffer

    root = tmp_path / "ds"
    collect("window-open", root, episodes=1, steps=3, policy="random", seed=1, image_size=16, progress=False)
    shard = next((root / "shards").glob("*.safetensors"))
    shard.write_bytes(shard.read_bytes()[:-100])
    with pytest.raises(DatasetError, match=rf"{shard.name}: tensor \w+: bytes .* \(truncated\?\)"):
        dataset_replay_buffer(root, batch_size=2)
