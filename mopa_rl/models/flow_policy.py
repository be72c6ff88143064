"""What every flow-matching policy here shares: normalizers, seeded noise, Euler sampling, I/O keys.

A subclass supplies ``encode(tensordict) -> TensorDict`` (observation -> conditioning of batch
``[B]``, computed once per observation, with the normalized state ``(B, d_s)`` under
:data:`NORM_STATE_KEY` and whatever its field reads) and ``velocity(cond, a_man, a_mob, tau)`` (the
joint vector field on the branches' normalized chunks ``(B, H, d_man)``, ``(B, H, d_mob)`` at flow
times ``tau (B,)``, returning both velocities in float32).
:class:`~mopa_rl.objectives.CoupledFlowMatchingLoss`, the chunk executor, evaluation and DAgger
only use this interface, so MoPA and the baselines train, act and are evaluated by the same code.

Persistence: :meth:`FlowPolicy.save` writes a policy folder (:mod:`mopa_rl.models.checkpoint`);
``save_pretrained`` / ``from_pretrained`` (``huggingface_hub.ModelHubMixin``) write the same folder
plus a model card and, for MoPA, the backbone as a Qwen3-VL folder, and read policy folders,
checkpoints and training runs (EMA weights by default), old ones included.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from functools import partial
from pathlib import Path
from typing import Any, ClassVar, Self

import torch
from huggingface_hub import ModelHubMixin, snapshot_download
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from mopa_rl.embodiment import Embodiment
from mopa_rl.keys import ACTION_CHUNK_KEY, ACTION_KEY, STATE_KEY
from mopa_rl.models.checkpoint import save_policy, save_pretrained_folder
from mopa_rl.models.config import PolicyConfig
from mopa_rl.models.euler import euler_sample
from mopa_rl.normalization import Normalizer, NormStats

__all__ = ["NORM_STATE_KEY", "FlowPolicy"]

#: The normalized state in the conditioning tensordict of :meth:`FlowPolicy.encode`.
NORM_STATE_KEY = "state"

#: ``save_pretrained``'s README.md (the hub mixin fills in ``card_data``).
MODEL_CARD = """---
{{ card_data }}
---

A [mopa-rl](https://MoPA-policy.github.io) flow-matching policy. Load it with mopa-rl installed:

```python
from mopa_rl.models import FlowPolicy

policy = FlowPolicy.from_pretrained("path/or/repo-id")  # eval mode, EMA weights if any
```

`config.json` holds the policy config (`model_type`, architecture, embodiment), `model.safetensors`
every weight and normalization statistic. A MoPA policy's `backbone/` is a standard Qwen3-VL folder:
`transformers.Qwen3VLForConditionalGeneration.from_pretrained("<folder>/backbone")`.
"""


class FlowPolicy(
    TensorDictModuleBase,
    ModelHubMixin,
    library_name="mopa-rl",
    pipeline_tag="robotics",
    tags=["flow-matching", "mobile-manipulation", "torchrl"],
    model_card_template=MODEL_CARD,
):
    """Base of the flow-matching policies (flow time: ``tau = 0`` noise, ``tau = 1`` data).

    Reads ``self.in_keys`` (set by the subclass); writes ``("vla_action", "chunk")`` ``(B, H, A)``
    and ``"action"`` (its first step) in raw action units. Owns the state and action normalizers
    (buffers, saved with the weights); the flow lives in normalized action space.

    Args:
        cfg: the policy config.
        embodiment: action split (``d_man``, ``d_mob``) and cameras.
        norm_stats: ``{"state": NormStats, "action": NormStats}`` (identity when ``None``).
    """

    def __init__(
        self,
        cfg: PolicyConfig,
        embodiment: Embodiment,
        norm_stats: Mapping[str, NormStats] | None = None,
    ) -> None:
        super().__init__()
        self.cfg = cfg
        self.embodiment = embodiment
        stats = _check_stats(norm_stats, cfg.state_dim, embodiment.action_dim)
        self.state_normalizer = Normalizer(stats["state"], cfg.state_norm, cfg.state_norm_min_scale)
        self.action_normalizer = Normalizer(
            stats["action"], cfg.action_norm, cfg.action_norm_min_scale
        )
        self.out_keys = [ACTION_CHUNK_KEY, ACTION_KEY]
        self.generator: torch.Generator | None = None
        #: Inference only: the starting noise is scaled by this (1: sample the learned
        #: distribution; 0: integrate the flow from its mean, a deterministic policy).
        self.noise_scale = 1.0

    #: ``(folder, *, ema, device, expected) -> policy``: how ``from_pretrained`` opens a local
    #: folder. :mod:`mopa_rl.checkpoints` sets it to its ``load_trained_policy`` (the run layout
    #: and the concrete classes sit above this module: importing them here would be a cycle);
    #: ``mopa_rl.models`` imports that module, so it is set whenever this class exists.
    folder_loader: ClassVar[Callable[..., FlowPolicy] | None] = None

    # -- sizes --------------------------------------------------------------------------------
    @property
    def chunk_size(self) -> int:
        return self.cfg.chunk_size

    @property
    def device(self) -> torch.device:
        return self.action_normalizer.shift.device

    def set_seed(self, seed: int) -> None:
        """Draw the sampler's noise from a generator seeded with ``seed`` (reproducible chunks)."""
        self.generator = torch.Generator(device=self.device).manual_seed(seed)

    # -- inputs -------------------------------------------------------------------------------
    def _state(self, td: TensorDictBase) -> torch.Tensor:
        state = td.get(STATE_KEY, None)
        if state is None:
            raise KeyError(f"missing {STATE_KEY}: expected (B, {self.cfg.state_dim}) float")
        if state.ndim != 2 or state.shape[-1] != self.cfg.state_dim:
            raise ValueError(
                f"{STATE_KEY}: expected (B, {self.cfg.state_dim}), got {tuple(state.shape)}"
            )
        return state.to(self.device, torch.float32)

    @staticmethod
    def _check_batch(tensordict: TensorDictBase) -> None:
        if tensordict.batch_dims != 1:
            raise ValueError(
                f"expected a tensordict with batch dims [B], got {tensordict.batch_size}"
            )

    # -- sampling -----------------------------------------------------------------------------
    def sample_noise(
        self, batch: int, generator: torch.Generator | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Independent standard-normal starting chunks ``(B, H, d_man)``, ``(B, H, d_mob)``."""
        gen = generator if generator is not None else self.generator
        h, dev = self.chunk_size, self.device
        if gen is not None and gen.device != dev:
            raise ValueError(
                f"noise generator is on {gen.device} but the policy is on {dev} "
                "(call set_seed after moving the policy, or pass a generator on its device)"
            )
        man = torch.randn(batch, h, self.embodiment.d_man, generator=gen, device=dev)
        mob = torch.randn(batch, h, self.embodiment.d_mob, generator=gen, device=dev)
        if self.noise_scale != 1.0:
            man, mob = man * self.noise_scale, mob * self.noise_scale
        return man, mob

    def sample_chunk(
        self, tensordict: TensorDictBase, generator: torch.Generator | None = None
    ) -> torch.Tensor:
        """Whole-body chunk ``(B, H, A)`` in raw action units; one encoding, N field evaluations."""
        cond = self.encode(tensordict)
        noise = self.sample_noise(cond.batch_size[0], generator)
        velocity = partial(self.velocity, cond)
        a_man, a_mob = euler_sample(velocity, *noise, self.cfg.num_inference_steps)
        return self.action_normalizer.unnormalize(self.embodiment.merge(a_man, a_mob))

    def forward(
        self, tensordict: TensorDictBase, generator: torch.Generator | None = None
    ) -> TensorDictBase:
        """Write ``("vla_action", "chunk")`` ``(B, H, A)`` and ``"action"`` ``(B, A)``.

        An unbatched tensordict (batch ``[]``) is treated as a batch of one.
        """
        work = tensordict.unsqueeze(0) if tensordict.batch_dims == 0 else tensordict
        chunk = self.sample_chunk(work, generator)
        if tensordict.batch_dims == 0:
            chunk = chunk.squeeze(0)
        tensordict.set(ACTION_CHUNK_KEY, chunk)
        tensordict.set(ACTION_KEY, chunk[..., 0, :])
        return tensordict

    # -- persistence --------------------------------------------------------------------------
    def save(self, path: str | Path) -> None:
        """Write weights (safetensors), config (json) and, for MoPA, the backbone config and
        tokenizer files to directory ``path``; :func:`mopa_rl.models.load_policy` reads it back
        (:func:`mopa_rl.checkpoints.load_trained_policy` also takes training runs)."""
        save_policy(self, path)

    def _save_pretrained(self, save_directory: Path) -> None:
        """``save_pretrained``'s files: the policy folder, for MoPA with ``backbone/``."""
        save_pretrained_folder(self, save_directory)

    @classmethod
    def _from_pretrained(
        cls,
        *,
        model_id: str,
        revision: str | None,
        cache_dir: str | Path | None,
        force_download: bool,
        local_files_only: bool,
        token: str | bool | None,
        device: torch.device | str | None = None,
        ema: bool = True,
        **model_kwargs: Any,
    ) -> Self:
        """``from_pretrained(path_or_repo, device=None, ema=True)``: a local policy folder,
        checkpoint or training run (:func:`mopa_rl.checkpoints.resolve`), else a hub repository
        id (downloaded with ``snapshot_download``). Returns the policy in eval mode; raises
        ``TypeError`` when the folder holds another class than ``cls``."""
        # The mixin copies config.json entries named like __init__ arguments ("embodiment" of a
        # policy folder; a run folder's config.json is the training config) into the keyword
        # arguments; the policy folder itself is the source of truth for them.
        for name in cls._hub_mixin_init_parameters:
            model_kwargs.pop(name, None)
        if model_kwargs:
            raise TypeError(
                f"{cls.__name__}.from_pretrained got unexpected arguments {sorted(model_kwargs)} "
                "(accepted: device, ema and the hub download options)"
            )
        path = Path(model_id)
        if not path.exists():
            path = Path(
                snapshot_download(
                    model_id,
                    revision=revision,
                    cache_dir=cache_dir,
                    force_download=force_download,
                    local_files_only=local_files_only,
                    token=token,
                )
            )
        if FlowPolicy.folder_loader is None:
            raise RuntimeError("mopa_rl.checkpoints was not imported (import mopa_rl.models)")
        return FlowPolicy.folder_loader(path, ema=ema, device=device, expected=cls)  # type: ignore[return-value]


def _check_stats(
    stats: Mapping[str, NormStats] | None, state_dim: int, action_dim: int
) -> dict[str, NormStats]:
    stats = dict(stats or {})
    want = {"state": state_dim, "action": action_dim}
    for name, dim in want.items():
        if name not in stats:  # explicit CPU tensors: stays valid under a meta/cuda device context
            ones = torch.ones(dim, device="cpu")
            stats[name] = NormStats(torch.zeros(dim, device="cpu"), ones, -ones, ones)
        if stats[name].dim != dim:
            raise ValueError(f"norm_stats[{name!r}] has dim {stats[name].dim}, expected {dim}")
    return stats
