"""MoPA model: Qwen3-VL backbone adapter, query banks, structured MoT decoder, policy; and the
state-only baseline (:class:`StateMLPPolicy`), both :class:`FlowPolicy` subclasses.

Entry points: :func:`make_policy` (config -> policy), :func:`load_policy` (policy folder ->
policy; training runs and EMA weights: :func:`mopa_rl.checkpoints.load_trained_policy`),
``FlowPolicy.save_pretrained`` / ``MoPAPolicy.from_pretrained`` (Hugging Face hub mixin: a policy
folder with a model card and, for MoPA, the backbone as a transformers Qwen3-VL folder),
:func:`make_chunk_executor` (receding-horizon execution of chunks), :class:`MoTDecoder` (the
decoder alone).
Hydra users call :func:`register_configs` before composing ``configs/model/*.yaml``.
"""

# mopa_rl.checkpoints (run layout, EMA weights) gives FlowPolicy.from_pretrained its folder loader.
import mopa_rl.checkpoints  # noqa: F401
from mopa_rl.models.checkpoint import save_policy
from mopa_rl.models.chunking import make_chunk_executor
from mopa_rl.models.config import (
    BackboneConfig,
    DecoderConfig,
    MLPConfig,
    PolicyConfig,
    register_configs,
)
from mopa_rl.models.factory import load_policy, make_policy
from mopa_rl.models.flow_policy import FlowPolicy
from mopa_rl.models.mot import MoTDecoder
from mopa_rl.models.policy import MoPAPolicy
from mopa_rl.models.state_mlp import StateMLPPolicy

__all__ = [
    "BackboneConfig",
    "DecoderConfig",
    "FlowPolicy",
    "MLPConfig",
    "MoPAPolicy",
    "MoTDecoder",
    "PolicyConfig",
    "StateMLPPolicy",
    "load_policy",
    "make_chunk_executor",
    "make_policy",
    "register_configs",
    "save_policy",
]
