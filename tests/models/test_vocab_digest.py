"""The Qwen vocabulary file is checked against its pinned sha256 before a tokenizer is built."""

from __future__ import annotations

import hashlib
from pathlib import Path

import pytest

from mopa_rl.models import tokenizer as tok


def test_the_installed_vocabulary_has_the_pinned_digest() -> None:
    path = tok.qwen_vocab_file()
    assert hashlib.sha256(path.read_bytes()).hexdigest() == tok.QWEN_VOCAB_SHA256


def test_another_vocabulary_fails_naming_the_file_and_both_digests(tmp_path: Path) -> None:
    good = tok.qwen_vocab_file().read_bytes()
    bad = tmp_path / "qwen.tiktoken"
    bad.write_bytes(good[:-2] + b"\n")  # one rank line shortened
    got = hashlib.sha256(bad.read_bytes()).hexdigest()
    with pytest.raises(ValueError, match=rf"{bad}.*sha256 {got}, expected {tok.QWEN_VOCAB_SHA256}"):
        tok.check_vocab_digest(bad)
    with pytest.raises(FileNotFoundError, match="missing"):
        tok.check_vocab_digest(tmp_path / "nowhere.tiktoken")


def test_a_tokenizer_is_not_built_from_a_tampered_file(monkeypatch, tmp_path: Path) -> None:
    bad = tmp_path / "qwen.tiktoken"
    bad.write_bytes(b"not a vocabulary\n")

    def tampered() -> Path:
        tok.check_vocab_digest(bad)
        return bad

    monkeypatch.setattr(tok, "qwen_vocab_file", tampered)
    with pytest.raises(ValueError, match="reinstall it"):
        tok.build_qwen_tokenizer(300)
