"""The reasoning navigator of RCM (docs/models.md) and its seq2seq ablation, in torch.

At step t, with panorama {v_t,j} and instruction encodings {w_i}:
    history context   v_t = attention(h_{t-1}, {v_t,j});  h_t = LSTM([v_t, a_{t-1}], h_{t-1})
    textual context   c_text = attention(h_t, {w_i})
    visual context    c_vis  = attention(c_text, {v_t,j})
    action            p_k = softmax([h_t, c_text, c_vis] W_c (u_k W_u)^T)
with attention(q, X) = sum_j softmax(q W_q (x_j W_x)^T) x_j. With `cross_modal=False` (the
"- cross-modal reasoning" row) h_{t-1} attends to both modalities and the LSTM follows.
`TrajectoryCell` (history context + trajectory LSTM) is also the matching critic's trajectory encoder.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from . import conventions as K
from .vocabulary import PAD


@dataclass(frozen=True)
class NavigatorConfig:
    vocab_size: int
    feature_dim: int  # D of the image features; inputs are D + 128 with orientation
    embedding_dim: int = K.EMBEDDING_DIM
    language_hidden: int = K.HIDDEN
    trajectory_hidden: int = K.HIDDEN
    history_attention_dim: int = K.HISTORY_ATTENTION_DIM
    text_attention_dim: int = K.TEXT_ATTENTION_DIM
    visual_attention_dim: int = K.VISUAL_ATTENTION_DIM
    action_dim: int = K.ACTION_DIM  # W_c and W_u project to this
    dropout: float = K.DROPOUT
    cross_modal: bool = True  # False: the seq2seq baseline of the ablation

    @property
    def input_dim(self) -> int:
        return K.input_dim(self.feature_dim)


class Attention(nn.Module):
    """attention(q, X) = sum_j softmax(q W_q (x_j W_x)^T) x_j, masked."""

    def __init__(self, query_dim: int, context_dim: int, inner_dim: int) -> None:
        super().__init__()
        self.w_q = nn.Linear(query_dim, inner_dim, bias=False)
        self.w_x = nn.Linear(context_dim, inner_dim, bias=False)

    def forward(self, query: torch.Tensor, context: torch.Tensor, mask: torch.Tensor | None = None,
                keys: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """query [B, Q], context [B, N, C], mask [B, N] (True = valid) -> ([B, C], weights [B, N]).
        `keys` is `context @ W_x` when the caller has it cached."""
        keys = self.w_x(context) if keys is None else keys
        scores = torch.bmm(keys, self.w_q(query).unsqueeze(2)).squeeze(2)
        if mask is not None:
            scores = scores.masked_fill(~mask, float("-inf"))
        weights = torch.softmax(scores, dim=1)
        return torch.bmm(weights.unsqueeze(1), context).squeeze(1), weights


class InstructionEncoder(nn.Module):
    """Word embedding (300) + LSTM (512) over the instruction: {w_i}."""

    def __init__(self, vocab_size: int, embedding_dim: int, hidden: int, dropout: float) -> None:
        super().__init__()
        self.embedding = nn.Embedding(vocab_size, embedding_dim, padding_idx=PAD)
        self.lstm = nn.LSTM(embedding_dim, hidden, batch_first=True)
        self.drop = nn.Dropout(dropout)

    def forward(self, tokens: torch.Tensor, lengths: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        emb = self.drop(self.embedding(tokens))
        packed = nn.utils.rnn.pack_padded_sequence(emb, lengths.cpu(), batch_first=True, enforce_sorted=False)
        out, _ = self.lstm(packed)
        out, _ = nn.utils.rnn.pad_packed_sequence(out, batch_first=True, total_length=tokens.shape[1])
        mask = torch.arange(tokens.shape[1], device=tokens.device)[None, :] < lengths.to(tokens.device)[:, None]
        return self.drop(out), mask


class TrajectoryCell(nn.Module):
    """History context: v_t = attention(h_{t-1}, panorama); h_t = LSTM([v_t, a_{t-1}], h_{t-1})."""

    def __init__(self, input_dim: int, hidden: int, attention_dim: int, dropout: float) -> None:
        super().__init__()
        self.hidden = hidden
        self.history_attention = Attention(hidden, input_dim, attention_dim)
        self.lstm = nn.LSTMCell(2 * input_dim, hidden)
        self.drop = nn.Dropout(dropout)

    def init_state(self, batch: int, device: torch.device) -> tuple[torch.Tensor, torch.Tensor]:
        z = torch.zeros(batch, self.hidden, device=device)
        return z, z.clone()

    def forward(self, panorama: torch.Tensor, prev_action: torch.Tensor,
                state: tuple[torch.Tensor, torch.Tensor]) -> tuple[torch.Tensor, tuple[torch.Tensor, torch.Tensor]]:
        h, c = state
        v_t, _ = self.history_attention(self.drop(h), panorama)
        h, c = self.lstm(torch.cat([v_t, prev_action], dim=1), (h, c))
        return v_t, (h, c)


class Navigator(nn.Module):
    """pi(a_t | s_t): the reasoning navigator (cross_modal=True) or the seq2seq ablation."""

    def __init__(self, cfg: NavigatorConfig) -> None:
        super().__init__()
        self.cfg = cfg
        d = cfg.input_dim
        self.encoder = InstructionEncoder(cfg.vocab_size, cfg.embedding_dim, cfg.language_hidden, cfg.dropout)
        self.trajectory = TrajectoryCell(d, cfg.trajectory_hidden, cfg.history_attention_dim, cfg.dropout)
        text_query = cfg.trajectory_hidden
        self.text_attention = Attention(text_query, cfg.language_hidden, cfg.text_attention_dim)
        # cross-modal: c_text queries the panorama; seq2seq: the history context is reused as is
        self.visual_attention = Attention(cfg.language_hidden, d, cfg.visual_attention_dim) if cfg.cross_modal else None
        self.w_c = nn.Linear(cfg.trajectory_hidden + cfg.language_hidden + d, cfg.action_dim, bias=False)
        self.w_u = nn.Linear(d, cfg.action_dim, bias=False)
        self.drop = nn.Dropout(cfg.dropout)

    def encode(self, tokens: torch.Tensor, lengths: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.encoder(tokens, lengths)

    def init_state(self, batch: int, device: torch.device) -> tuple[torch.Tensor, torch.Tensor]:
        return self.trajectory.init_state(batch, device)

    def step(self, words: torch.Tensor, word_mask: torch.Tensor, panorama: torch.Tensor, candidates: torch.Tensor,
             cand_mask: torch.Tensor, prev_action: torch.Tensor, state: tuple[torch.Tensor, torch.Tensor]
             ) -> tuple[torch.Tensor, tuple[torch.Tensor, torch.Tensor]]:
        """One decision. panorama [B, 36, D+128], candidates [B, K, D+128] (0 = STOP) -> logits [B, K]."""
        panorama = self.drop(panorama)
        if self.cfg.cross_modal:
            _, state = self.trajectory(panorama, prev_action, state)
            h_t = state[0]
            c_text, _ = self.text_attention(self.drop(h_t), words, word_mask)
            c_vis, _ = self.visual_attention(c_text, panorama)
        else:
            h_prev = state[0]
            c_text, _ = self.text_attention(self.drop(h_prev), words, word_mask)
            c_vis, state = self.trajectory(panorama, prev_action, state)  # v_t = attention(h_{t-1}, panorama)
            h_t = state[0]
        query = self.w_c(self.drop(torch.cat([h_t, c_text, c_vis], dim=1)))  # [B, A]
        keys = self.w_u(self.drop(candidates))  # [B, K, A]
        logits = torch.bmm(keys, query.unsqueeze(2)).squeeze(2)
        return logits.masked_fill(~cand_mask, float("-inf")), state
