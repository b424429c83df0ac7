"""The navigator as it was computed before the fast path (docs/models.md, "Computing it fast"): a
reference implementation kept for the equivalence tests only. It takes the weights of a
`rcm_core.model.Navigator` (same parameter names) and runs the original step-by-step forward: the
instruction LSTM over packed sequences, the textual keys recomputed at every decision, `nn.Dropout`,
`nn.LSTMCell`, fp32, one `step` per decision with the environment in the loop."""

from __future__ import annotations

import numpy as np
import torch
from rcm_core.conventions import STOP
from rcm_core.model import NavigatorConfig
from rcm_core.vocabulary import PAD
from torch import nn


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


class ReferenceNavigator(nn.Module):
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


def reference_teacher_loss(policy: ReferenceNavigator, vocab, env, episodes: list) -> torch.Tensor:
    """The supervised loss of the original trainer: teacher forcing, one decision per environment step,
    mean -log pi(a*_t | s_t) over the active steps."""
    obs = env.reset(episodes)
    tokens, lengths = vocab.batch([e.instruction for e in episodes])
    words, word_mask = policy.encode(torch.from_numpy(tokens), torch.from_numpy(lengths))
    b = len(episodes)
    state = policy.init_state(b, torch.device("cpu"))
    prev = torch.zeros(b, policy.cfg.input_dim)
    nll, active = [], []
    for _ in range(env.max_steps + 1):
        on = ~obs.done
        pano = torch.from_numpy(np.concatenate([obs.panorama, obs.view_orient], axis=2))
        cand, mask = torch.from_numpy(obs.cand_feat), torch.from_numpy(obs.cand_mask)
        logits, state = policy.step(words, word_mask, pano, cand, mask, prev, state)
        target = torch.from_numpy(np.where(on, obs.teacher, STOP))
        nll.append(-torch.log_softmax(logits, 1).gather(1, target[:, None]).squeeze(1))
        active.append(torch.from_numpy(on).float())
        prev = cand[torch.arange(b), target]
        obs = env.step(target.numpy())
        if env.all_done:
            break
    mask = torch.stack(active)
    return (torch.stack(nll) * mask).sum() / mask.sum()
