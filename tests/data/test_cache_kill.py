"""A conversion killed half-way (SIGKILL) never leaves a cache entry that a later run would use."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import torch

from mopa_rl.data import make_demo_buffer
from mopa_rl.keys import ACTION_KEY

REPO = Path(__file__).resolve().parents[2]

_CHILD = """
import sys, time
from mopa_rl.data import make_demo_buffer

def pause(done, total):
    if done < total:
        print("HALF", done, total, flush=True)
        time.sleep(600)  # the parent kills us here, with rows half written

make_demo_buffer(sys.argv[1], cache_dir=sys.argv[2], progress=False, on_progress=pause)
"""


def test_sigkilled_conversion_is_rebuilt_by_the_next_run(suite: dict, tmp_path: Path) -> None:
    cache = suite["cache"]
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    # stderr goes to a file: a pipe nobody drains would block a chatty child before "HALF"
    stderr = (tmp_path / "child.stderr").open("w")
    child = subprocess.Popen(
        [sys.executable, "-c", textwrap.dedent(_CHILD), str(suite["root"]), str(cache)],
        env=env,
        stdout=subprocess.PIPE,
        stderr=stderr,
        bufsize=1,
        text=True,
    )
    try:
        for line in child.stdout:  # skip log lines until the child reports it is half-way
            if line.startswith("HALF"):
                break
        else:
            child.wait(timeout=60)
            raise AssertionError(
                f"the conversion never paused: {(tmp_path / 'child.stderr').read_text()}"
            )
        builds = list(cache.glob(".build-*"))
        assert len(builds) == 1 and (builds[0] / "storage").is_dir()
        child.send_signal(signal.SIGKILL)
        assert child.wait(timeout=60) == -signal.SIGKILL
    finally:
        if child.poll() is None:
            child.kill()
        child.stdout.close()
        stderr.close()
    assert [p for p in cache.iterdir() if not p.name.startswith(".")] == []  # nothing committed
    buf = make_demo_buffer(suite["root"], cache_dir=cache, progress=False)
    assert buf.meta.built and len(buf) == 25
    assert not list(cache.glob(".build-*")), "the killed build's folder is cleaned up"
    first = suite["episodes"][0]["actions"][:, [0, 1, 2, 3, 4, 5, 6, 7, 10, 11, 12]]
    assert torch.equal(buf.storage.get(torch.arange(5)).get(ACTION_KEY), torch.from_numpy(first))
    assert not make_demo_buffer(suite["root"], cache_dir=cache, progress=False).meta.built
