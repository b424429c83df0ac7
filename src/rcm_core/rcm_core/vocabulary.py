"""Tokenizer and vocabulary of instructions (built from the train split), and optional GloVe vectors.

Special tokens: `<PAD>` = 0, `<UNK>` = 1, `<BOS>` = 2, `<EOS>` = 3. Instructions are truncated to 80
tokens (RCM), `<EOS>` included. The vocabulary travels inside checkpoints, so a model always reads
instructions the way it was trained to.
"""

from __future__ import annotations

import re
from collections import Counter
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

PAD, UNK, BOS, EOS = 0, 1, 2, 3
SPECIALS = ("<PAD>", "<UNK>", "<BOS>", "<EOS>")
MAX_INSTRUCTION_TOKENS = 80
_TOKEN = re.compile(r"[a-z0-9]+(?:['-][a-z0-9]+)*|[.,!?;]")
_PUNCTUATION = frozenset(".,!?;")


def tokenize(text: str) -> list[str]:
    """Lower-case words and punctuation; other characters (control, non-ASCII symbols) are dropped."""
    return _TOKEN.findall(text.lower())


NO_READABLE_WORDS = "it has no words the tokenizer reads"  # a refusal reason (also in the REFUSE move)


class Vocabulary:
    def __init__(self, words: Iterable[str]) -> None:
        words = list(words)
        if tuple(words[:4]) != SPECIALS:
            raise ValueError(f"a vocabulary must start with {SPECIALS}")
        if len(set(words)) != len(words):
            raise ValueError("duplicate words in the vocabulary")
        self.words = words
        self.index = {w: i for i, w in enumerate(words)}

    @classmethod
    def build(cls, texts: Iterable[str], min_count: int = 5) -> Vocabulary:
        counts = Counter(t for text in texts for t in tokenize(text))
        kept = sorted(w for w, c in counts.items() if c >= min_count)
        return cls(list(SPECIALS) + kept)

    def __len__(self) -> int:
        return len(self.words)

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Vocabulary) and self.words == other.words

    def encode(self, text: str, max_len: int = MAX_INSTRUCTION_TOKENS) -> list[int]:
        """Token ids ending with <EOS>, at most `max_len` long in all."""
        ids = [self.index.get(t, UNK) for t in tokenize(text)][: max_len - 1]
        return ids + [EOS]

    def decode(self, ids: Iterable[int]) -> str:
        out = []
        for i in ids:
            if i == EOS:
                break
            if i not in (PAD, BOS):
                out.append(self.words[i] if 0 <= i < len(self.words) else "<UNK>")
        return " ".join(out)

    def batch(self, texts: list[str], max_len: int = MAX_INSTRUCTION_TOKENS) -> tuple[np.ndarray, np.ndarray]:
        """[B, L] int64 ids (PAD-padded) and their lengths."""
        enc = [self.encode(t, max_len) for t in texts]
        lengths = np.array([len(e) for e in enc], np.int64)
        out = np.full((len(enc), int(lengths.max(initial=1))), PAD, np.int64)
        for i, e in enumerate(enc):
            out[i, : len(e)] = e
        return out, lengths


@dataclass(frozen=True)
class Coverage:
    """How much of an instruction a vocabulary can read: its words (punctuation aside), the known ones,
    and the unknown ones in order of appearance (each once)."""

    words: int
    known: int
    unknown: tuple[str, ...]

    @property
    def share(self) -> float:
        return self.known / self.words if self.words else 0.0

    def refusal(self, min_share: float) -> str | None:
        """Why an instruction cannot be followed (or scored) with this coverage, or None."""
        if self.share >= min_share and self.words:
            return None
        if not self.words:
            return f"{NO_READABLE_WORDS} (letters a-z and digits)"
        return (f"only {self.known} of its {self.words} words are in the vocabulary ({100 * self.share:.0f} % < "
                f"min_known_share {100 * min_share:.0f} %)")

    def warning(self, limit: int = 8) -> str | None:
        """A note naming the unknown words, or None when every word is known."""
        if not self.unknown:
            return None
        shown = ", ".join(repr(w) for w in self.unknown[:limit]) + (" ..." if len(self.unknown) > limit else "")
        return f"{self.words - self.known} of {self.words} words are not in the vocabulary: {shown}"


def coverage(vocab: Vocabulary, text: str) -> Coverage:
    words = [t for t in tokenize(text) if t not in _PUNCTUATION]
    unknown = [w for w in words if w not in vocab.index]
    return Coverage(len(words), len(words) - len(unknown), tuple(dict.fromkeys(unknown)))


def load_glove(path: Path, vocab: Vocabulary, dim: int) -> np.ndarray:
    """[len(vocab), dim] initial embedding from a GloVe text file; words it lacks keep a small random init."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: GloVe file not found")
    rng = np.random.default_rng(0)
    table = rng.normal(0, 0.1, (len(vocab), dim)).astype(np.float32)
    table[PAD] = 0
    found = 0
    with path.open("r", encoding="utf-8", errors="strict") as f:
        for lineno, line in enumerate(f, 1):
            parts = line.rstrip("\n").split(" ")
            if len(parts) != dim + 1:
                raise ValueError(f"{path}: line {lineno}: expected a word and {dim} numbers, got {len(parts) - 1}")
            if parts[0] in vocab.index:
                try:
                    table[vocab.index[parts[0]]] = np.array(parts[1:], np.float32)
                except ValueError:
                    raise ValueError(f"{path}: line {lineno}: a vector entry is not a number") from None
                found += 1
    if found == 0:
        raise ValueError(f"{path}: no word of the vocabulary has a vector")
    return table
