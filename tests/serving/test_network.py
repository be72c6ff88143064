"""The network policy server: the handshake states the checkpoint's schema, a client gets the
in-process chunk for the same seed, and bad requests get an error reply naming the key while the
server serves on."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from websockets.sync.client import connect

from mopa_rl.checkpoints import load_trained_policy
from mopa_rl.embodiment import Embodiment
from mopa_rl.keys import ACTION_CHUNK_KEY
from mopa_rl.models import PolicyConfig, make_policy
from mopa_rl.serving.network import PolicyClient, PolicyServer, PolicyServerError
from mopa_rl.serving.wire import WireError, pack, unpack


@pytest.fixture(scope="module")
def served(tmp_path_factory, policy):
    """A tiny checkpoint saved and loaded back, served on a free localhost port."""
    path = tmp_path_factory.mktemp("ckpt")
    policy.save(path)
    loaded = load_trained_policy(path, device="cpu")
    with PolicyServer(loaded, port=0) as server:
        yield loaded, server


def _request(td) -> dict:
    """A client's view of observation row 0: HxWx3 images, the state vector, the instruction."""
    images = {k: v[0].permute(1, 2, 0).numpy() for k, v in td["observation", "image"].items()}
    state = td["observation", "state"][0].numpy()
    return {"images": images, "state": state, "instruction": td["language_instruction"][0]}


def test_the_client_gets_the_in_process_chunk_for_the_same_seed(served, obs) -> None:
    policy, server = served
    td = obs(1, seed=3)
    with torch.no_grad():
        policy.set_seed(42)
        expected = policy(td.clone())[ACTION_CHUNK_KEY][0].numpy()
    with PolicyClient(server.url) as client:
        first = client.infer(**_request(td), seed=42)
        other = client.infer(**_request(td), seed=43)
        again = client.infer(**_request(td), seed=42)
        unseeded = client.infer(**_request(td))
    assert first["chunk"].dtype == np.float32 and first["chunk"].shape == (4, 11)
    assert np.array_equal(first["chunk"], expected) and np.array_equal(again["chunk"], expected)
    assert np.array_equal(first["action"], expected[0])
    assert not np.allclose(other["chunk"], expected) and unseeded["chunk"].shape == (4, 11)


def test_the_handshake_states_the_schema_of_the_checkpoint(served) -> None:
    policy, server = served
    with PolicyClient(server.url) as client:
        meta = client.metadata
        assert client.send({"type": "metadata"}) == meta
    assert meta["cameras"] == {c: {"shape": [64, 64, 3], "dtype": "uint8"} for c in policy.cameras}
    assert meta["state"]["shape"] == [42] and meta["instruction"] == "str"
    assert meta["action"]["chunk_shape"] == [4, 11] and meta["action"]["n_exec"] == 2
    assert meta["action"]["names"] == list(policy.embodiment.action_names)


def _bad_requests(good: dict) -> list[tuple[dict, str, str]]:
    """(request, key the error names, words it must contain)."""
    head, hand = good["images"]["fetch_head"], good["images"]["fetch_hand"]
    nan_state = good["state"].copy()
    nan_state[[3, 7]] = np.nan
    return [
        ({**good, "images": {"fetch_head": head}}, "images/fetch_hand", "missing camera; expected uint8 (64, 64, 3)"),
        ({**good, "images": {"fetch_head": head, "fetch_hand": hand[:32]}}, "images/fetch_hand", "got uint8 (32, 64, 3)"),
        ({**good, "images": {"fetch_head": head.astype(np.float32), "fetch_hand": hand}}, "images/fetch_head", "got float32"),
        ({**good, "images": {**good["images"], "wrist2": hand}}, "images/wrist2", "unknown camera(s) ['wrist2']"),
        ({**good, "state": good["state"][:40]}, "state", "expected float32 or float64 (42,), got shape (40,)"),
        ({**good, "state": good["state"].astype(np.int64)}, "state", "got int64 (42,)"),
        ({**good, "state": nan_state}, "state", "2 non-finite value(s) (NaN/inf) at indices [3, 7]"),
        ({k: v for k, v in good.items() if k != "state"}, "state", "missing"),
        ({k: v for k, v in good.items() if k != "instruction"}, "instruction", "expected a non-empty str"),
        ({**good, "camera": head}, "camera", "unknown key(s) ['camera']"),
        ({**good, "seed": -1}, "seed", "expected an int in [0, 2**63)"),
        ({**good, "type": "act"}, "type", "expected 'infer' or 'metadata'"),
    ]  # fmt: skip


def test_bad_requests_get_an_error_naming_the_key_and_the_server_serves_on(served, obs) -> None:
    _, server = served
    good = _request(obs(1, seed=0))
    with PolicyClient(server.url) as client:
        for request, key, words in _bad_requests(good):
            with pytest.raises(PolicyServerError) as info:
                client.send({"type": "infer", "id": 7, **request})
            assert info.value.key == key and words in str(info.value), (key, str(info.value))
        assert client.infer(**good, seed=1)["chunk"].shape == (4, 11)  # still serving


def test_undecodable_messages_get_an_error_reply_too(served) -> None:
    _, server = served
    with connect(server.url) as ws:
        unpack(ws.recv())  # the handshake
        for raw, words in [
            (b"\xc1 not msgpack", "not a msgpack message"),
            ("a text frame", "expected a binary msgpack frame"),
            (pack({"state": {"__ndarray__": True, "data": b"abc", "dtype": "<f4", "shape": [2]}}), "bad array"),
            (pack([1, 2]), "expected 'infer' or 'metadata'"),
        ]:  # fmt: skip
            ws.send(raw)
            reply = unpack(ws.recv())
            assert reply["type"] == "error" and words in reply["error"], reply


def test_arrays_cross_the_wire_with_dtype_and_shape() -> None:
    message = {"a": np.arange(6, dtype=np.int16).reshape(2, 3), "b": [np.float64(1.5)], "c": "x"}
    back = unpack(pack(message))
    assert back["a"].dtype == np.int16 and np.array_equal(back["a"], message["a"])
    assert back["b"] == [1.5] and back["c"] == "x"
    with pytest.raises(WireError, match="bad array"):
        unpack(pack({"x": {"__ndarray__": True, "data": b"12345", "dtype": "<f4", "shape": [1]}}))


def test_the_schema_follows_the_embodiment_not_fetch() -> None:
    """A 17-D robot with three cameras and a 30-D state: the server asks for exactly that."""
    names = tuple(f"j{i}" for i in range(17))
    robot = Embodiment(
        name="three_camera_17d",
        action_names=names,
        manip_indices=tuple(range(14)),
        mobile_indices=(14, 15, 16),
        robot_action_names=names,
        robot_action_source=tuple(range(17)),
        cameras=("head", "left_wrist", "right_wrist"),
    )
    torch.manual_seed(0)
    policy = make_policy(PolicyConfig(image_size=[64, 64], state_dim=30), embodiment=robot).eval()
    rng = np.random.default_rng(0)
    images = {c: rng.integers(0, 256, (64, 64, 3), dtype=np.uint8) for c in robot.cameras}
    state = rng.standard_normal(30).astype(np.float32)
    with PolicyServer(policy, port=0) as server, PolicyClient(server.url) as client:
        assert sorted(client.metadata["cameras"]) == sorted(robot.cameras)
        assert client.metadata["state"]["shape"] == [30]
        out = client.infer(images, state, "tidy the table", seed=0)
        assert out["chunk"].shape == (4, 17)
        with pytest.raises(PolicyServerError, match="images/right_wrist: missing camera"):
            client.infer({c: images[c] for c in robot.cameras[:2]}, state, "tidy the table")
