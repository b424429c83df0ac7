"""Checkpoints of the stack's models: weights, config, vocabulary and feature dimension in one file.

Loading uses `torch.load(weights_only=True)` (no unpickling of arbitrary objects) and refuses a file
of the wrong kind, a feature dimension other than the data's, or a vocabulary other than expected,
with a message that names the file and the mismatch.
"""

from __future__ import annotations

from dataclasses import asdict, fields
from pathlib import Path
from typing import Any

import torch

from .errors import CheckpointError  # noqa: F401  (re-exported: callers import it from here)
from .vocabulary import Vocabulary

FORMAT = "rcm-checkpoint/1"


def save_checkpoint(path: Path, kind: str, model: torch.nn.Module, config: Any, vocab: Vocabulary,
                    extra: dict | None = None) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    blob = {"format": FORMAT, "kind": kind, "config": asdict(config), "vocab": list(vocab.words),
            "feature_dim": int(config.feature_dim), "state_dict": {k: v.detach().cpu() for k, v in
                                                                   model.state_dict().items()},
            "extra": extra or {}}
    save_atomic(blob, path)


def save_atomic(obj: Any, path: Path) -> None:
    """torch.save to a temporary file, then rename it: a process killed while writing (a sitting's end)
    leaves the previous file whole, never a half-written one."""
    path = Path(path)
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(obj, tmp)
    tmp.replace(path)


def _read_blob(path: Path) -> dict:
    if not path.is_file():
        raise CheckpointError(f"{path}: checkpoint not found")
    try:
        blob = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # torch raises many types for a corrupt or foreign file
        raise CheckpointError(f"{path}: not a readable checkpoint ({type(e).__name__}: {str(e)[:200]})") from None
    if not isinstance(blob, dict) or blob.get("format") != FORMAT:
        raise CheckpointError(f"{path}: not an {FORMAT} file")
    return blob


def checkpoint_vocabulary(path: Path) -> Vocabulary:
    """The vocabulary a checkpoint of either kind reads (to train or score on another world's data
    with a model's own words: the words it lacks read as <UNK>)."""
    path = Path(path)
    try:
        return Vocabulary(_read_blob(path)["vocab"])
    except (KeyError, TypeError, ValueError) as e:
        raise CheckpointError(f"{path}: holds no readable vocabulary ({e})") from None


def read_checkpoint(path: Path, kind: str, feature_dim: int | None = None,
                    vocab: Vocabulary | None = None) -> dict:
    path = Path(path)
    blob = _read_blob(path)
    if blob.get("kind") != kind:
        raise CheckpointError(f"{path}: holds a {blob.get('kind')!r} model, expected {kind!r}")
    if feature_dim is not None and blob["feature_dim"] != feature_dim:
        raise CheckpointError(f"{path}: trained on features of dimension {blob['feature_dim']}, "
                              f"the data has {feature_dim}")
    if vocab is not None and blob["vocab"] != vocab.words:
        raise CheckpointError(f"{path}: its vocabulary ({len(blob['vocab'])} words) differs from the expected "
                              f"one ({len(vocab)} words)")
    return blob


def load_model(path: Path, kind: str, factory: Any, config_cls: Any, feature_dim: int | None = None,
               vocab: Vocabulary | None = None) -> tuple[torch.nn.Module, Vocabulary, dict]:
    blob = read_checkpoint(path, kind, feature_dim, vocab)
    config = blob["config"] if isinstance(blob.get("config"), dict) else {}
    unknown = sorted(set(config) - {f.name for f in fields(config_cls)})
    if unknown:
        raise CheckpointError(f"{path}: its model config has fields this version does not know "
                              f"({', '.join(map(str, unknown))}): it was written by a newer version")
    try:
        cfg = config_cls(**config)
    except TypeError as e:
        raise CheckpointError(f"{path}: its model config does not fit this version ({e})") from None
    model = factory(cfg)
    try:
        model.load_state_dict(blob["state_dict"])
    except RuntimeError as e:
        raise CheckpointError(f"{path}: weights do not fit the config ({str(e)[:300]})") from None
    return model, Vocabulary(blob["vocab"]), blob
