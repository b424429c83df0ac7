"""The matching critic V_beta of RCM: a speaker p_beta(X | tau), and the intrinsic reward.

Trajectory encoder: the navigator's `TrajectoryCell` (history attention over each visited panorama,
LSTM on [v_t, a_t]) gives {h_t}. Language decoder: its own 300-d embedding, LSTM 512, attention
(dim 512) over {h_t}, then Linear -> Tanh -> Linear -> softmax over the vocabulary.
R_intr = p_beta(X | tau) ** (1 / |X|): the geometric mean of the per-word probabilities, in [0, 1].

`view_context` (a deviation, on by default): the decoder also attends over every view of every
visited panorama and reads the attended view with the word. Through {h_t} alone the speaker hardly
learns room and object names (they are hardly more likely under the instruction's own path than
under a path of another house); docs/experiments.md, "What the matching critic reads", has the measurement.

`blind` makes the same model the instruction prior p(X): it reads one zero step whatever the path,
so it learns only which instructions are likely. It is not R_intr: `critic_check` subtracts its
per-word log-likelihood from the critic's, which removes how predictable an instruction is from the
score (a diagnostic; docs/experiments.md, "The instruction prior, and the speaker of pipeline v11").
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import torch
from torch import nn

from . import conventions as K
from .checkpoint import CheckpointError
from .model import Attention, Dropout, TrajectoryCell, compute_dtype
from .vocabulary import BOS, PAD


@dataclass(frozen=True)
class CriticConfig:
    vocab_size: int
    feature_dim: int
    embedding_dim: int = K.EMBEDDING_DIM
    trajectory_hidden: int = K.HIDDEN
    history_attention_dim: int = K.HISTORY_ATTENTION_DIM
    decoder_hidden: int = K.HIDDEN
    attention_dim: int = K.HIDDEN
    dropout: float = K.DROPOUT
    view_context: bool = False  # the decoder also attends over every view of the path
    blind: bool = False  # the instruction prior p(X): the path is never read

    @property
    def input_dim(self) -> int:
        return K.input_dim(self.feature_dim)


class SpeakerMemory(NamedTuple):
    """What the decoder attends over: {h_t} [B, T, H] and its mask [B, T]; with `view_context`, every
    view of the path [B, T * 36, D+128] and its mask, else None."""
    states: torch.Tensor
    mask: torch.Tensor
    views: torch.Tensor | None = None
    view_mask: torch.Tensor | None = None


class MatchingCritic(nn.Module):
    def __init__(self, cfg: CriticConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.trajectory = TrajectoryCell(cfg.input_dim, cfg.trajectory_hidden, cfg.history_attention_dim, cfg.dropout)
        self.embedding = nn.Embedding(cfg.vocab_size, cfg.embedding_dim, padding_idx=PAD)
        self.decoder = nn.LSTM(cfg.embedding_dim, cfg.decoder_hidden, batch_first=True)
        self.attention = Attention(cfg.decoder_hidden, cfg.trajectory_hidden, cfg.attention_dim)
        read = cfg.decoder_hidden + cfg.trajectory_hidden
        if cfg.view_context:
            self.view_attention = Attention(cfg.decoder_hidden, cfg.input_dim, cfg.attention_dim)
            read += cfg.input_dim
        self.projection = nn.Sequential(nn.Linear(read, cfg.decoder_hidden),
                                        nn.Tanh(), Dropout(cfg.dropout),
                                        nn.Linear(cfg.decoder_hidden, cfg.vocab_size))
        self.drop = Dropout(cfg.dropout)

    def encode(self, panoramas: torch.Tensor, actions: torch.Tensor, steps: torch.Tensor
               ) -> tuple[SpeakerMemory, tuple[torch.Tensor, torch.Tensor]]:
        """panoramas [B, T, 36, D+128], actions [B, T, D+128] (the action taken at each step),
        steps [B] valid lengths -> (what the decoder attends over, the final state)."""
        if self.cfg.blind:  # one zero step: neither the views nor the path's length reach the decoder
            panoramas = panoramas.new_zeros((panoramas.shape[0], 1) + tuple(panoramas.shape[2:]))
            actions = actions.new_zeros((actions.shape[0], 1, actions.shape[2]))
            steps = torch.ones_like(steps)
        b, t = panoramas.shape[:2]
        mask = torch.arange(t, device=panoramas.device)[None, :] < steps.to(panoramas.device)[:, None]
        panoramas = self.drop(panoramas.to(compute_dtype(panoramas)))  # cast once, not per use
        # h_t = LSTM([v_t, a_t], h_{t-1}): the action taken at each step is the cell's action input
        _, hs, state, _ = self.trajectory.sequence(panoramas, actions, self.trajectory.init_state(b, panoramas.device),
                                                active=mask)
        if not self.cfg.view_context:
            return SpeakerMemory(hs, mask), state
        v = panoramas.shape[2]
        views = panoramas.reshape(b, t * v, panoramas.shape[3])
        return SpeakerMemory(hs, mask, views, mask[:, :, None].expand(b, t, v).reshape(b, t * v)), state

    def token_log_probs(self, panoramas: torch.Tensor, actions: torch.Tensor, steps: torch.Tensor,
                        tokens: torch.Tensor, lengths: torch.Tensor) -> torch.Tensor:
        """log p(w_i | w_<i, tau) for each target token (instruction tokens ending in <EOS>): [B, L], 0 at PAD."""
        memory, (h, c) = self.encode(panoramas, actions, steps)
        b, length = tokens.shape
        inputs = torch.cat([torch.full((b, 1), BOS, dtype=tokens.dtype, device=tokens.device), tokens[:, :-1]], 1)
        dec, _ = self.decoder(self.drop(self.embedding(inputs)), (h.unsqueeze(0), c.unsqueeze(0)))
        logits = self._word_logits(dec, memory).float()
        logp = torch.log_softmax(logits, -1).gather(2, tokens.unsqueeze(2)).squeeze(2)
        valid = torch.arange(length, device=tokens.device)[None, :] < lengths.to(tokens.device)[:, None]
        return logp * valid

    def _word_logits(self, dec: torch.Tensor, memory: SpeakerMemory) -> torch.Tensor:
        """dec [B, L, H] decoder states -> vocabulary logits [B, L, V], attending over {h_t} (and the
        views, with `view_context`), all L at once."""
        attended, _ = self.attention(dec, memory.states, memory.mask)  # L queries at once
        read = [dec.to(attended.dtype), attended]
        if memory.views is not None:
            read.append(self.view_attention(dec, memory.views.to(attended.dtype), memory.view_mask)[0])
        return self.projection(self.drop(torch.cat(read, 2)))

    @torch.no_grad()
    def generate(self, panoramas: torch.Tensor, actions: torch.Tensor, steps: torch.Tensor, max_len: int,
                 eos: int, sample: bool = False, generator: torch.Generator | None = None) -> torch.Tensor:
        """Speak an instruction for each trajectory (greedy or sampled): [B, <= max_len] ids ending in <EOS>."""
        memory, (h, c) = self.encode(panoramas, actions, steps)
        b = panoramas.shape[0]
        word = torch.full((b, 1), BOS, dtype=torch.long, device=panoramas.device)
        state = (h.unsqueeze(0), c.unsqueeze(0))
        out, done = [], torch.zeros(b, dtype=torch.bool, device=panoramas.device)
        for _ in range(max_len):
            dec, state = self.decoder(self.embedding(word), state)
            logits = self._word_logits(dec, memory)[:, 0].float()
            logits[:, PAD] = float("-inf")
            logits[:, BOS] = float("-inf")
            nxt = (torch.multinomial(torch.softmax(logits, -1), 1, generator=generator) if sample
                   else logits.argmax(-1, keepdim=True))
            nxt = torch.where(done[:, None], torch.full_like(nxt, PAD), nxt)
            out.append(nxt)
            done |= nxt[:, 0] == eos
            word = nxt
            if done.all():
                break
        return torch.cat(out, 1)

    def loss(self, panoramas, actions, steps, tokens, lengths) -> torch.Tensor:
        """Teacher-forced negative log-likelihood per token (the pre-training objective)."""
        return token_nll(self.token_log_probs(panoramas, actions, steps, tokens, lengths), lengths)

    def instruction_log_prob(self, panoramas, actions, steps, tokens, lengths) -> torch.Tensor:
        """log p(X | tau) = sum_i log p(w_i | w_<i, tau) per trajectory: [B] (beam re-ranking uses it)."""
        return self.token_log_probs(panoramas, actions, steps, tokens, lengths).sum(1)

    def intrinsic_reward(self, panoramas, actions, steps, tokens, lengths) -> torch.Tensor:
        """R_intr = exp(mean_i log p(w_i | w_<i, tau)) per trajectory, in [0, 1]: [B]."""
        return length_normalised(self.instruction_log_prob(panoramas, actions, steps, tokens, lengths), lengths)


def require_kind(critic: MatchingCritic, blind: bool, source: object) -> MatchingCritic:
    """`critic` when it is the kind asked for (with `blind` the instruction prior, else a matching
    critic); else CheckpointError naming `source`: a path-blind speaker cannot score paths."""
    if critic.cfg.blind != blind:
        raise CheckpointError(f"{source}: a path-blind instruction prior (critic.blind), not a matching critic"
                              if critic.cfg.blind else f"{source}: a matching critic, not an instruction prior "
                              "(train one with --set critic.blind=true)")
    return critic


def token_nll(token_log_probs: torch.Tensor, lengths: torch.Tensor) -> torch.Tensor:
    """Mean negative log-likelihood per target token from `token_log_probs` [B, L] (0 at PAD)."""
    return -token_log_probs.sum() / lengths.sum()


def length_normalised(log_prob: torch.Tensor, lengths: torch.Tensor) -> torch.Tensor:
    """p(X | tau) ** (1 / |X|) from log p(X | tau) [B] and the token counts |X| [B]."""
    return torch.exp(log_prob / lengths.to(log_prob.device).clamp(min=1))
