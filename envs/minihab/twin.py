"""What the demonstrator would do from a state another policy reached, played out in a twin env.

A :class:`DemonstratorTwin` is a second, state-mode env of the same MiniHAB skill. Given a
:class:`~mopa_rl.envs.sim_state.SimState` saved from the env a learner drives, it restores the
state, lets the demonstrator act from there and reports its actions and outcome. The learner's env
is only read (saving a state changes nothing), so it goes on bit for bit as if nothing had been
simulated. Two uses:

- DAgger's chunk-consistent labels: the demonstrator's next ``H`` actions from a visited state;
- the takeover diagnostic: can the demonstrator still finish the episode from where the learner
  is (:mod:`mopa_rl.eval.takeover`)?

The twin renders nothing (the demonstrator reads the simulator), so a play-out step costs what a
state-mode step costs (about 15 ms on one core), plus one scene rebuild per restore.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torchrl.envs.utils import step_mdp

from mopa_rl.keys import ACTION_KEY

from ..sim_state import SimState, restore_state
from .demonstrators import MiniHABDemonstrator

__all__ = ["DemonstratorTwin", "Playout"]


@dataclass(frozen=True)
class Playout:
    """The demonstrator's play-out from one saved state (``B`` sub-envs).

    Attributes:
        actions: its actions ``float32 (B, T, A)``, ``T`` = the steps played; after a sub-env's
            episode ended its rows repeat the last action it took (a chunk label's padding).
        success: the task reported success at some step before the episode ended ``(B,)``.
        steps: steps each sub-env played before its episode ended or the play-out stopped
            ``(B,)`` int64.
        phase: the demonstrator's phase in the saved state, per sub-env (``"drive"``, ...).
    """

    actions: torch.Tensor
    success: torch.Tensor
    steps: torch.Tensor
    phase: list[str]


class DemonstratorTwin:
    """A state-mode twin of a MiniHAB skill env in which the demonstrator plays from saved states.

    Args:
        env_id: the skill (``"MiniHAB-PickApple-v0"``); states of other skills are refused.
        num_envs: the batch size of the states it will be given.
        max_episode_steps: the time limit of the env the states come from (its episodes end
            where theirs would).
        coach: play the coaching demonstrator (see :class:`~.demonstrators.skills.SkillPolicy`).
    """

    def __init__(
        self,
        env_id: str,
        *,
        num_envs: int = 1,
        max_episode_steps: int | None = None,
        coach: bool = False,
    ) -> None:
        from .. import make_env  # the factory imports this package: resolved at call time

        # The scene is rebuilt only when a state of another episode comes (a rebuild costs more
        # than the whole play-out of a chunk): consecutive states of one episode share it.
        self.env = make_env(
            env_id,
            num_envs=num_envs,
            obs_mode="state",
            max_episode_steps=max_episode_steps,
            reconfiguration_freq=0,
        )
        self.demonstrator = MiniHABDemonstrator(self.env, coach=coach)
        self._built_for: tuple[int, ...] | None = None

    def play(self, state: SimState, steps: int, *, until_done: bool = True) -> Playout:
        """Restore ``state`` and let the demonstrator act for at most ``steps`` steps.

        ``until_done``: stop early once every sub-env's episode has ended (success ends a MiniHAB
        episode, as the time limit does); ``False`` plays all ``steps`` (padding as said).

        Raises:
            ValueError: ``steps < 1``, or ``state`` is of another skill or batch size.
        """
        if steps < 1:
            raise ValueError(f"a play-out needs at least one step, got steps={steps}")
        td = restore_state(self.env, state, rebuild=state.seeds != self._built_for)
        self._built_for = state.seeds
        phase = self.demonstrator.phases()
        B = self.env.num_envs
        ended = torch.zeros(B, dtype=torch.bool)
        success = torch.zeros(B, dtype=torch.bool)
        played = torch.zeros(B, dtype=torch.int64)
        actions: list[torch.Tensor] = []
        with torch.no_grad():
            for _ in range(steps):
                action = self.demonstrator.actions()
                if actions:  # an ended sub-env repeats its last action
                    action = torch.where(ended[:, None], actions[-1], action)
                actions.append(action)
                td = self.env.step(td.set(ACTION_KEY, action))
                nxt = td["next"]
                live = ~ended
                played += live.long()
                success |= live & nxt["success"].reshape(B).cpu()
                ended |= nxt["done"].reshape(B).cpu()
                if until_done and bool(ended.all()):
                    break
                td = step_mdp(td)
        return Playout(torch.stack(actions, dim=1), success, played, phase)

    def close(self) -> None:
        self.env.close()

    def __enter__(self) -> DemonstratorTwin:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
