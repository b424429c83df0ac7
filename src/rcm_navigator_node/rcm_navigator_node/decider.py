"""The navigator node's ROS-free core: turns observations into moves with a loaded navigator.

Owns per-episode state (encoded instruction, trajectory LSTM state, previous action) and the match
between an observation and its instruction (observations name their instruction by key; one that
arrives before its instruction waits for it). A new instruction drops any episode in progress, so it
starts over cleanly. Greedy by default; sampling as an option.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from rcm_interfaces_py.messages import MoveCommand, Observation, instruction_key, normalize_instruction
from rcm_sim_node.geometry import view_orientation

from .checkpoint import load_model
from .language import UNK
from .model import Navigator, NavigatorConfig

DEFAULT_CHECKPOINT = Path(__file__).resolve().parent / "assets" / "navigator_default.pt"


@dataclass
class _Episode:
    serial: int
    step: int
    state: tuple[torch.Tensor, torch.Tensor]
    prev: torch.Tensor
    last_move: MoveCommand | None = None


class Decider:
    def __init__(self, checkpoint: Path | None = None, mode: str = "greedy", seed: int = 0,
                 device: str = "cpu") -> None:
        if mode not in ("greedy", "sample"):
            raise ValueError(f"decision mode {mode!r} is not 'greedy' or 'sample'")
        self.device = torch.device(device)
        path = Path(checkpoint) if checkpoint else DEFAULT_CHECKPOINT
        model, self.vocab, blob = load_model(path, "navigator", Navigator, NavigatorConfig)
        self.model: Navigator = model.to(self.device).float().eval()
        self.feature_dim = int(blob["feature_dim"])
        self.checkpoint = path
        self.mode = mode
        self.generator = torch.Generator().manual_seed(seed)
        self.instruction: str | None = None
        self.key: str | None = None
        self.words: tuple[torch.Tensor, torch.Tensor] | None = None
        self.episode: _Episode | None = None
        self.waiting: Observation | None = None  # an observation whose instruction has not arrived yet
        self.unknown_words = (0, 0)  # (unknown, total) tokens of the current instruction

    @torch.no_grad()
    def set_instruction(self, text: str) -> MoveCommand | None:
        """A new instruction (raises InstructionError if unusable); answers a waiting observation."""
        text = normalize_instruction(text)
        if text == self.instruction:
            return None
        self.instruction, self.key = text, instruction_key(text)
        tokens, lengths = self.vocab.batch([text])
        ids = tokens[0, : lengths[0] - 1]
        self.unknown_words = (int((ids == UNK).sum()), len(ids))
        self.words = self.model.encode(torch.from_numpy(tokens).to(self.device), torch.from_numpy(lengths))
        self.episode = None  # start over cleanly
        waiting, self.waiting = self.waiting, None
        if waiting is not None and waiting.instruction_key == self.key:
            return self.decide(waiting)
        return None

    @torch.no_grad()
    def decide(self, obs: Observation) -> MoveCommand | None:
        """The move for an observation; None while its instruction has not arrived. Raises ValueError."""
        if obs.feature_dim != self.feature_dim:
            raise ValueError(f"observation has features of dimension {obs.feature_dim}; the navigator "
                             f"({self.checkpoint}) expects {self.feature_dim}")
        if obs.instruction_key != self.key:
            self.waiting = obs
            return None
        ep = self.episode
        if ep is not None and ep.serial == obs.episode and ep.last_move is not None \
                and obs.step == ep.last_move.step:
            return ep.last_move  # the simulator re-sent an observation: answer it the same way again
        if ep is None or ep.serial != obs.episode:
            if obs.step != 0:
                raise ValueError(f"observation joins episode {obs.episode} at step {obs.step}; waiting for the next "
                                 "episode")
            ep = self.episode = _Episode(obs.episode, 0, self.model.init_state(1, self.device),
                                         torch.zeros(1, self.model.cfg.input_dim, device=self.device))
        elif obs.step != ep.step:
            raise ValueError(f"observation for step {obs.step} of episode {obs.episode}, expected step {ep.step}")
        pano = np.concatenate([obs.panorama, view_orientation(obs.heading, obs.elevation)], axis=1)
        cands = np.zeros((1 + len(obs.candidates), self.model.cfg.input_dim), np.float32)
        for i, c in enumerate(obs.candidates):
            cands[1 + i] = c.feature
        pano_t = torch.from_numpy(pano).unsqueeze(0).to(self.device)
        cand_t = torch.from_numpy(cands).unsqueeze(0).to(self.device)
        mask = torch.ones(1, len(cands), dtype=torch.bool, device=self.device)
        logits, ep.state = self.model.step(*self.words, pano_t, cand_t, mask, ep.prev, ep.state)
        if self.mode == "sample":
            action = int(torch.multinomial(torch.softmax(logits, 1), 1, generator=self.generator))
        else:
            action = int(logits.argmax(1))
        ep.prev = cand_t[:, action]
        ep.step += 1
        ep.last_move = MoveCommand(obs.episode, obs.step, action)
        return ep.last_move
