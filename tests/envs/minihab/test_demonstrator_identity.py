"""The demonstrators' actions are pinned: a refactoring of the demonstrator code must leave every
action of these episodes unchanged (demos generated before and after are the same for the same
seeds).

Fingerprints were recorded with the demonstrators as of 2026-12-18 (two seeds per skill, state
mode): the episode length, the success flag and sums of the 11-D actions. Equal code gives bit-equal
actions; the relative tolerance only absorbs the order of float summation."""

from __future__ import annotations

import pytest
import torch

from mopa_rl.envs import make_demonstrator
from mopa_rl.envs.minihab import SUITES

SEEDS = (0, 7)

#: (env id, seed) -> (steps, success, sum of actions, sum of |actions|)
FINGERPRINTS: dict[tuple[str, int], tuple[int, bool, float, float]] = {
    ("MiniHAB-PickApple-v0", 0): (88, True, 63.5371927884523, 352.49381295553326),
    ("MiniHAB-PickApple-v0", 7): (97, True, 77.99851050068216, 348.8815216971079),
    ("MiniHAB-PickBowl-v0", 0): (108, True, 76.19781907409899, 364.1686534971311),
    ("MiniHAB-PickBowl-v0", 7): (124, True, 82.7091413186578, 393.38805746283134),
    ("MiniHAB-PlaceApple-v0", 0): (82, True, 31.122928489060058, 322.74036939476383),
    ("MiniHAB-PlaceApple-v0", 7): (88, True, 29.855201218508824, 338.4508447568378),
    ("MiniHAB-PlaceBowl-v0", 0): (119, True, -26.5085313153074, 379.52238742332673),
    ("MiniHAB-PlaceBowl-v0", 7): (126, True, -30.920195881522364, 366.8922111707435),
    ("MiniHAB-OpenFridge-v0", 0): (159, True, 58.37360769432023, 527.1053175487259),
    ("MiniHAB-OpenFridge-v0", 7): (174, True, 69.09806458830849, 597.3881527761052),
    ("MiniHAB-OpenDrawer-v0", 0): (126, True, 56.47022647684864, 496.7883341359718),
    ("MiniHAB-OpenDrawer-v0", 7): (128, True, 51.04150250984591, 429.61126184730347),
    ("MiniHAB-CloseDrawer-v0", 0): (130, True, 31.95490971194019, 473.9820100434854),
    ("MiniHAB-CloseDrawer-v0", 7): (132, True, 35.78957059933154, 483.24858124049376),
}


def fingerprint(env, seed: int) -> tuple[int, bool, float, float]:
    demonstrator = make_demonstrator(env)
    td = env.reset(seed=seed)
    actions = []
    for _ in range(env.max_episode_steps):
        td = demonstrator(td)
        actions.append(td["action"].clone())
        td = env.step(td)["next"]
        if bool(td["done"]):
            break
    a = torch.cat(actions).double()
    return len(actions), bool(td["success"]), float(a.sum()), float(a.abs().sum())


@pytest.mark.sim
@pytest.mark.parametrize("env_id", SUITES["MiniHAB-SetTable"])
def test_demonstrator_actions_are_unchanged(minihab_env, env_id: str) -> None:
    env = minihab_env(env_id)
    for seed in SEEDS:
        steps, success, total, magnitude = fingerprint(env, seed)
        want = FINGERPRINTS[(env_id, seed)]
        assert (steps, success) == want[:2], (env_id, seed, steps, success)
        assert total == pytest.approx(want[2], rel=1e-9, abs=1e-9), (env_id, seed)
        assert magnitude == pytest.approx(want[3], rel=1e-9), (env_id, seed)
