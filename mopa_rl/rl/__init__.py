"""Reinforcement-learning fine-tuning of flow policies (ReinFlow-style noisy Euler chains + PPO).

- :mod:`.chain`: the noisy denoising chain of a :class:`~mopa_rl.models.FlowPolicy` and its exact
  log-likelihood;
- :mod:`.actor`: that chain as a TorchRL actor with ``get_dist`` (what ``ClipPPOLoss`` reads);
- :mod:`.value`: the critic on the state (and the skill);
- :mod:`.loss`: ``ClipPPOLoss`` with an optional KL penalty to the imitation start;
- :mod:`.env`: one RL decision per replanning step (rewards discounted per environment step);
- :mod:`.ppo`: the update (epochs of minibatches on GAE advantages);
- :mod:`.run`: the resumable fine-tuning loop behind ``scripts/rl.py``.
"""

from .actor import CHAIN_KEY, COND_KEY, EXEC_CHUNK_KEY, LOG_PROB_KEY, FlowNoiseActor
from .chain import ChainNoise, chain_log_prob, sample_chain
from .distribution import FlowChainDistribution
from .loss import FlowPPOLoss
from .value import StateValue

__all__ = [
    "CHAIN_KEY",
    "COND_KEY",
    "EXEC_CHUNK_KEY",
    "LOG_PROB_KEY",
    "ChainNoise",
    "FlowChainDistribution",
    "FlowNoiseActor",
    "FlowPPOLoss",
    "StateValue",
    "chain_log_prob",
    "sample_chain",
]
