"""The beam search's settings (`rcm_core.beam_search`), in a module without torch so that a
configuration (the trainer's, a node's parameters) can be read before torch is imported."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class BeamConfig:
    beam_size: int = 5
    speaker_weight: float = 0.95  # lambda of the re-ranking
