"""``scripts/serve.py`` through its entry point, as a user runs it: it serves a checkpoint on a free
port, prints where, and answers a client with the in-process chunk for the request's seed."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDict

from mopa_rl.keys import ACTION_CHUNK_KEY
from mopa_rl.models import PolicyConfig, make_policy
from mopa_rl.serving.network import PolicyClient

ROOT = Path(__file__).resolve().parents[2]


def test_serve_script_answers_a_client_like_the_policy_in_process(tmp_path: Path) -> None:
    torch.manual_seed(0)
    policy = make_policy(PolicyConfig(image_size=[64, 64])).eval()
    policy.save(tmp_path / "ckpt")
    rng = np.random.default_rng(0)
    images = {c: rng.integers(0, 256, (64, 64, 3), dtype=np.uint8) for c in policy.cameras}
    state = rng.standard_normal(42).astype(np.float32)
    td = TensorDict(
        {("observation", "image", c): torch.from_numpy(v).permute(2, 0, 1)[None]
         for c, v in images.items()}
        | {("observation", "state"): torch.from_numpy(state)[None]},
        batch_size=[1],
    )  # fmt: skip
    td["language_instruction"] = "open the drawer"
    with torch.no_grad():
        policy.set_seed(9)
        expected = policy(td)[ACTION_CHUNK_KEY][0].numpy()

    proc = subprocess.Popen(
        [sys.executable, str(ROOT / "scripts" / "serve.py"), f"checkpoint={tmp_path / 'ckpt'}",
         "port=0", "device=cpu"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=tmp_path,
        # Bit-equal chunks need the same intra-op thread count as this process (an earlier
        # in-process training test may have set it to one).
        env={**os.environ, "OMP_NUM_THREADS": str(torch.get_num_threads())},
    )  # fmt: skip
    try:
        lines = []
        for line in proc.stdout:  # until the server says where it listens
            lines.append(line)
            if found := re.search(r"listening on (ws://\S+)", line):
                break
        assert found, "".join(lines)
        with PolicyClient(found.group(1)) as client:
            assert client.metadata["action"]["chunk_shape"] == [4, 11]
            out = client.infer(images, state, "open the drawer", seed=9)
        assert np.array_equal(out["chunk"], expected)
    finally:
        proc.terminate()
        proc.wait(timeout=30)
    assert not any(tmp_path.glob("*.log")) and not (tmp_path / ".hydra").exists()  # no files left
