"""TorchRL interop (the ``torchrl`` extra): ``SNeRLTransform``, a SNeRL encoder as a TorchRL
environment transform in the style of TorchRL's R3M and VIP transforms (it reads the
multi-view pixels and camera matrices from a TensorDict, writes z, and declares z in the
observation spec); and ``dataset_replay_buffer``, a collected snerl dataset as a TorchRL
replay buffer of transitions, memory-mapped from its shards.

```python
import gymnasium, snerl.envs
from torchrl.envs import GymWrapper, TransformedEnv, Compose, CatFrames
from snerl.torchrl import SNeRLTransform

env = TransformedEnv(GymWrapper(gymnasium.make("snerl/window-open-v0")),
                     Compose(SNeRLTransform("runs/snerl/checkpoint.safetensors"),
                             CatFrames(N=2, dim=-1, in_keys=["z"])))   # the paper's frame stack
```
"""

from __future__ import annotations

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Composite, ReplayBuffer, Unbounded
from torchrl.data.replay_buffers.storages import Storage
from torchrl.envs.transforms import Transform

from snerl.errors import InputError
from snerl.store.dataset import Dataset
from snerl.torch import MultiViewEncoder


class SNeRLTransform(Transform):
    """``rgb`` uint8 [..., V, H, W, 3] and ``cam_to_world`` [..., V, 4, 4] -> ``z`` [..., D].

    ``encoder``: a :class:`snerl.torch.MultiViewEncoder` or the path of a snerl pretraining
    checkpoint. Frozen by default (``requires_grad=False``: z computed without gradients and
    the encoder's parameters fixed); with ``requires_grad=True`` it is a trainable module whose
    parameters the caller's optimiser owns. ``del_keys`` drops the pixels and camera matrices
    from the output (the spec too). Batched: any leading dimensions.
    """

    inplace = False

    def __init__(self, encoder, in_keys=("rgb", "cam_to_world"), out_keys=("z",), del_keys: bool = True,
                 requires_grad: bool = False):
        super().__init__(in_keys=list(in_keys), out_keys=list(out_keys))
        if len(self.in_keys) != 2 or len(self.out_keys) != 1:
            raise ValueError("SNeRLTransform: expected in_keys (pixels, cam_to_world) and one out key, "
                             f"got {self.in_keys} and {self.out_keys}")
        self.encoder = encoder if isinstance(encoder, MultiViewEncoder) else MultiViewEncoder.from_checkpoint(encoder)
        self.requires_grad = requires_grad
        if not requires_grad:
            self.encoder.freeze()
        self.del_keys = del_keys

    def _encode(self, images: torch.Tensor, poses: torch.Tensor) -> torch.Tensor:
        batch = images.shape[:-4]
        images, poses = images.reshape(-1, *images.shape[-4:]), poses.reshape(-1, *poses.shape[-3:])
        with torch.set_grad_enabled(self.requires_grad and torch.is_grad_enabled()):
            z = self.encoder(images, poses)
        return z.reshape(*batch, z.shape[-1])

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        pixels, poses = self.in_keys
        next_tensordict.set(self.out_keys[0], self._encode(next_tensordict.get(pixels), next_tensordict.get(poses)))
        if self.del_keys:
            next_tensordict.exclude(*self.in_keys, inplace=True)
        return next_tensordict

    forward = _call

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        return self._call(tensordict_reset)

    def transform_observation_spec(self, observation_spec):
        if not isinstance(observation_spec, Composite):
            raise ValueError("SNeRLTransform: the observation spec must be a Composite")
        pixels = observation_spec[self.in_keys[0]]
        observation_spec = observation_spec.clone()
        if self.del_keys:
            for key in self.in_keys:
                del observation_spec[key]
        observation_spec[self.out_keys[0]] = Unbounded(
            shape=torch.Size([*pixels.shape[:-4], self.encoder.latent_dim]), device=pixels.device,
            dtype=torch.float32)
        return observation_spec


# A scene's observation entries, as the environment names them.
OBSERVATION_KEYS = ("rgb", "cam_to_world", "state")


class DatasetStorage(Storage):
    """A snerl dataset as a read-only TorchRL storage of transitions: transition ``i`` is scene
    ``t`` of an episode with its action and, under ``next``, scene ``t + 1`` with the reward
    of the action (the last scene of an episode starts none: its next scene is not stored).
    Every shard is memory-mapped (:meth:`snerl.store.dataset.Dataset.episode_mapped`), so a
    batch reads its own rows and nothing is loaded whole."""

    def __init__(self, root, keys=OBSERVATION_KEYS):
        self.dataset = Dataset(root)
        self.episodes = [self.dataset.episode_mapped(i) for i in range(len(self.dataset))]
        missing = [k for k in (*keys, "action", "reward") if self.episodes and k not in self.episodes[0]]
        if missing:
            raise InputError(f"{self.dataset.root}: dataset has no {missing[0]!r} tensor "
                             f"(it has {sorted(self.episodes[0])})")
        self.keys = tuple(keys)
        counts = [max(int(s["scenes"]) - 1, 0) for s in self.dataset.shards]
        self.starts = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        super().__init__(max_size=int(self.starts[-1]))

    def __len__(self) -> int:
        return int(self.starts[-1])

    def _locate(self, index) -> tuple[np.ndarray, np.ndarray]:
        """Flat transition indices -> (episode, scene) arrays."""
        flat = np.arange(len(self))[index] if isinstance(index, slice) else np.asarray(index, dtype=np.int64)
        if flat.size and (flat.min() < 0 or flat.max() >= len(self)):
            raise IndexError(f"transition index out of range [0, {len(self)})")
        episode = np.searchsorted(self.starts, flat, side="right") - 1
        return episode, flat - self.starts[episode]

    def get(self, index) -> TensorDict:
        episode, scene = self._locate(index)
        shape = episode.shape
        episode, scene = episode.reshape(-1), scene.reshape(-1)

        def rows(key: str, offset: int) -> torch.Tensor:
            first = self.episodes[0][key] if self.episodes else np.zeros((0,))
            out = np.empty((episode.size, *first.shape[1:]), first.dtype)
            for e in np.unique(episode):
                sel = episode == e
                out[sel] = self.episodes[e][key][scene[sel] + offset]
            return torch.from_numpy(out).reshape(*shape, *first.shape[1:])

        last = np.array([int(self.dataset.shards[e]["scenes"]) - 2 for e in episode]).reshape(shape)
        flag = lambda v: torch.from_numpy(np.asarray(v, bool)).reshape(*shape, 1)  # noqa: E731
        data = {k: rows(k, 0) for k in self.keys}
        data["action"] = rows("action", 0)
        data["next"] = {**{k: rows(k, 1) for k in self.keys},
                        "reward": rows("reward", 0).reshape(*shape, 1),
                        # An episode ends at Meta-World's time limit, never in a terminal state.
                        "terminated": flag(np.zeros(shape)), "truncated": flag(scene.reshape(shape) == last),
                        "done": flag(scene.reshape(shape) == last)}
        return TensorDict(data, batch_size=shape)

    def set(self, cursor, data, *, set_cursor: bool = True):
        raise RuntimeError(f"{self.dataset.root}: a dataset storage is read-only (snerl collect writes datasets)")

    def contains(self, item) -> bool:
        return 0 <= int(item) < len(self)

    def state_dict(self) -> dict:
        return {"root": str(self.dataset.root), "keys": list(self.keys)}

    def load_state_dict(self, state_dict: dict) -> None:
        self.__init__(state_dict["root"], state_dict["keys"])

    def _empty(self):
        raise RuntimeError(f"{self.dataset.root}: a dataset storage is read-only")


def dataset_replay_buffer(root, batch_size: int, keys=OBSERVATION_KEYS, sampler=None, transform=None) -> ReplayBuffer:
    """The transitions of the snerl dataset at ``root`` as a TorchRL replay buffer (offline RL,
    behaviour cloning): ``rb.sample()`` gives a TensorDict of ``batch_size`` transitions with
    ``keys`` (default the environment's ``rgb``, ``cam_to_world``, ``state``), ``action``
    and ``next`` (the next scene's ``keys``, ``reward``, ``done``, ``terminated``,
    ``truncated``), read from the memory-mapped shards (:class:`DatasetStorage`).
    ``sampler`` defaults to TorchRL's uniform ``RandomSampler``."""
    return ReplayBuffer(storage=DatasetStorage(root, keys), sampler=sampler, batch_size=batch_size,
                        transform=transform, collate_fn=_as_sampled)


def _as_sampled(batch: TensorDict) -> TensorDict:
    """The storage returns batches already collated."""
    return batch
