"""Word-level tokenizer over every suite's instructions (fixed vocabulary, fixed length)."""

from __future__ import annotations

import functools
import re

import numpy as np

PAD, UNK = 0, 1
MAX_TOKENS = 20


def words(text: str) -> list[str]:
    return re.findall(r"[a-z0-9]+", text.lower())


@functools.lru_cache(maxsize=1)
def vocabulary() -> tuple[str, ...]:
    from envs.tasks import all_instructions

    vocab = sorted({w for text in all_instructions() for w in words(text)})
    return ("<pad>", "<unk>", *vocab)


def encode(text: str, length: int = MAX_TOKENS) -> np.ndarray:
    """Token ids (int32, padded with 0 to ``length``); unknown words map to 1."""
    index = {w: i for i, w in enumerate(vocabulary())}
    ids = [index.get(w, UNK) for w in words(text)]
    if len(ids) > length:
        raise ValueError(f"instruction has {len(ids)} words, more than the tokenizer's length {length}: {text!r}")
    return np.array(ids + [PAD] * (length - len(ids)), np.int32)


def decode(ids) -> str:
    vocab = vocabulary()
    return " ".join(vocab[int(i)] for i in ids if int(i) != PAD)
