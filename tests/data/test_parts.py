"""Building blocks: sharded storage, streaming statistics, skill names, the Hydra config."""

from __future__ import annotations

from dataclasses import fields
from pathlib import Path

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf
from tensordict import TensorDict
from torchrl.data import LazyMemmapStorage, TensorStorage

from mopa_rl.data import StreamingStats
from mopa_rl.data.config import DemoBufferConfig, register_configs
from mopa_rl.data.skills import instruction_from_skill, skill_name
from mopa_rl.data.storage import ShardedStorage

REPO = Path(__file__).resolve().parents[2]


def _shard(values: range) -> TensorStorage:
    v = torch.tensor(list(values))
    return TensorStorage(
        TensorDict({"v": v, ("o", "x"): v[:, None].float().expand(-1, 3)}, [len(v)])
    )


def test_sharded_storage_reads_across_shards_in_request_order(tmp_path: Path) -> None:
    storage = ShardedStorage([_shard(range(0, 4)), _shard(range(4, 6))])
    last = LazyMemmapStorage(5, scratch_dir=tmp_path / "s")
    storage.add_shard(last, writable=True)
    assert storage.free_rows() == 5 and len(storage) == 6
    rows = storage.append(
        TensorDict({"v": torch.tensor([6, 7, 8]), ("o", "x"): torch.full((3, 3), 7.0)}, [3])
    )
    assert rows.tolist() == [6, 7, 8] and len(storage) == 9 and storage.free_rows() == 2
    index = torch.tensor([[8, 0], [5, 3], [6, 4]])
    assert torch.equal(storage.get(index).get("v"), index)
    assert torch.equal(storage.gather("v", index), index)
    assert storage.gather(("o", "x"), index).shape == (3, 2, 3)
    assert storage.get(slice(2, 7)).get("v").tolist() == [2, 3, 4, 5, 6]
    with pytest.raises(IndexError):
        storage.get(torch.tensor([9]))
    with pytest.raises(RuntimeError, match="room for 2 rows"):
        storage.append(
            TensorDict({"v": torch.zeros(3, dtype=torch.long), ("o", "x"): torch.zeros(3, 3)}, [3])
        )
    with pytest.raises(RuntimeError, match="writable last shard"):
        storage.set(torch.tensor([1]), TensorDict({"v": torch.tensor([0])}, [1]))
    assert storage.state_dict() == {"shard_rows": [4, 2, 3]}


def test_streaming_stats_match_numpy_and_bound_the_quantile_rank_error() -> None:
    rng = np.random.default_rng(0)
    x = rng.standard_cauchy((60_000, 2)).astype(np.float32)  # heavy tails: a hard case
    small, big = StreamingStats(2, reservoir_size=100_000), StreamingStats(2, reservoir_size=8192)
    for i in range(0, len(x), 997):
        small.update(x[i : i + 997])
        big.update(x[i : i + 997])
    exact, approx = small.result(), big.result()
    x64 = x.astype(np.float64)
    np.testing.assert_allclose(exact.mean.numpy(), x64.mean(0), rtol=1e-6)
    np.testing.assert_allclose(approx.std.numpy(), x64.std(0), rtol=1e-6)
    np.testing.assert_allclose(exact.q01.numpy(), np.quantile(x64, 0.01, axis=0), rtol=1e-6)
    np.testing.assert_allclose(exact.q99.numpy(), np.quantile(x64, 0.99, axis=0), rtol=1e-6)
    sigma = np.sqrt(0.01 * 0.99 / 8192)
    for d in range(2):  # the estimate's rank lies within 4 sigma of the true one
        assert abs((x[:, d] <= approx.q01[d].item()).mean() - 0.01) < 4 * sigma
        assert abs((x[:, d] <= approx.q99[d].item()).mean() - 0.99) < 4 * sigma
    with pytest.raises(ValueError, match="empty stream"):
        StreamingStats(3).result()


@pytest.mark.parametrize(
    ("path", "skill", "instruction"),
    [
        ("data/set_table/pick/013_apple.h5", "pick/013_apple", "pick up the apple"),
        ("x/place/024_bowl.h5", "place/024_bowl", "place the bowl"),
        ("x/open/kitchen_counter.h5", "open/kitchen_counter", "open the kitchen counter"),
        ("x/close/fridge.h5", "close/fridge", "close the fridge"),
        ("out/MiniHAB-PickApple-v0.h5", "MiniHAB-PickApple-v0", "pick up the apple"),
        ("out/MiniHAB-OpenDrawer-v0.h5", "MiniHAB-OpenDrawer-v0", "open the drawer"),
        ("out/stack_two_cubes.h5", "stack_two_cubes", "stack two cubes"),
        # ManiSkill's files: a built-in id, and replay_trajectory's output suffixes
        ("demos/PickCube-v1.h5", "PickCube-v1", "pick up the cube"),
        (
            "d/MiniHAB-CloseDrawer-v0.state.pd_joint_delta_pos.physx_cpu.h5",
            "MiniHAB-CloseDrawer-v0.state.pd_joint_delta_pos.physx_cpu",
            "close the drawer",
        ),
    ],
)
def test_skill_names_and_derived_instructions(path: str, skill: str, instruction: str) -> None:
    assert skill_name(path) == skill
    assert instruction_from_skill(skill) == instruction


def test_yaml_mirrors_the_config_dataclass_and_typos_fail() -> None:
    yaml = OmegaConf.load(REPO / "configs" / "data" / "demo.yaml")
    assert list(yaml.keys()) == ["defaults", *(f.name for f in fields(DemoBufferConfig))]
    register_configs()
    with initialize_config_dir(config_dir=str(REPO / "configs"), version_base="1.3"):
        cfg = compose(overrides=["+data=demo", "data.paths=[a,b]", "data.horizon=8"])
        assert cfg.data.horizon == 8 and cfg.data.paths == ["a", "b"]
        assert OmegaConf.to_object(cfg.data) == DemoBufferConfig(paths=["a", "b"], horizon=8)
        with pytest.raises(Exception, match="horizn"):
            compose(overrides=["+data=demo", "data.horizn=8"])
        with pytest.raises(Exception, match="horizon"):
            compose(overrides=["+data=demo", "data.horizon=many"])
