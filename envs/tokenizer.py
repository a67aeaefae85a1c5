"""Word-level tokenizer with a fixed vocabulary (``vocabulary.txt``) and a fixed length.

The vocabulary is a file, not derived from the suites: a word's id is its line, and the shipped bases'
instruction embeddings are indexed by those ids, so the file is append-only. A new word in a shipped suite
goes at its end (``tests/test_envs.py`` fails until it is there); the policies' embedding tables hold 64
ids. A suite of one's own may use words outside it: they read as ``<unk>`` (the env warns).
"""

from __future__ import annotations

import functools
import os
import re

import numpy as np

PAD, UNK = 0, 1
MAX_TOKENS = 20


def words(text: str) -> list[str]:
    return re.findall(r"[a-z0-9]+", text.lower())


VOCABULARY_FILE = os.path.join(os.path.dirname(__file__), "vocabulary.txt")


@functools.lru_cache(maxsize=1)
def vocabulary() -> tuple[str, ...]:
    with open(VOCABULARY_FILE) as f:
        return tuple(line.strip() for line in f if line.strip())


def unknown_words(text: str) -> list[str]:
    """The words of ``text`` that the vocabulary lacks (they encode as ``<unk>``)."""
    known = set(vocabulary())
    return [w for w in words(text) if w not in known]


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
