"""The reasoning navigator of RCM (docs/models.md) and its seq2seq ablation, in torch.

At step t, with panorama {v_t,j} and instruction encodings {w_i}:
    history context   v_t = attention(h_{t-1}, {v_t,j});  h_t = LSTM([v_t, a_{t-1}], h_{t-1})
    textual context   c_text = attention(h_t, {w_i})
    visual context    c_vis  = attention(c_text, {v_t,j})
    action            p_k = softmax([h_t, c_text, c_vis] W_c (u_k W_u)^T)
with attention(q, X) = sum_j softmax(q W_q (x_j W_x)^T) x_j. With `cross_modal=False` (the
"- cross-modal reasoning" row) h_{t-1} attends to both modalities and the LSTM follows.
`TrajectoryCell` (history context + trajectory LSTM) is also the matching critic's trajectory encoder.

What the code does for speed without changing what it computes (docs/models.md, "Computing it fast"):
the instruction LSTM runs over the padded words (its outputs at the valid positions are those of the
packed run; padding is masked everywhere downstream), the textual keys {w_i} W_x are computed once
per instruction, dropout draws its masks from int64 draws (p = 0.5: one bit per element; other p:
16 bits), and the LSTM cell's gate
matmuls are plain linears, so bf16 autocast (`precision`) runs them on the matrix units while the
cell's elementwise state update stays in fp32. When the previous actions of T decisions are known in
advance (teacher forcing, replay), `decide_sequence` runs only the trajectory LSTM's recurrence step
by step: h_t does not depend on c_text, c_vis or the scores, so those, the panorama keys and the
previous actions' LSTM input projection are computed for all T steps at once. `step` is
`decide_sequence` with T = 1. `decide_sequence` is `walk_sequence` (the recurrence, which reads no
words unless `text_feedback`) then `score_walk` (the words, the views, the scores): one walk can be
scored under several instructions (the names contrast).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

import torch
import torch.nn.functional as F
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
    # True: the trajectory LSTM also reads the previous decision's textual context (a deviation, as
    # the follower of Speaker-Follower and R2R-EnvDrop feed their attended state back); docs/models.md
    text_feedback: bool = False
    # > 0: [h_t, c_text, c_vis] pass a tanh layer of this width before W_c (a deviation: the paper's
    # action query is linear in the three contexts); 0 = as published
    action_hidden: int = 0
    # False: dropout reaches only the image features of views and candidates, not their orientation
    # (R2R-EnvDrop keeps the angle features whole); True = as before, the whole D + 128 is dropped
    drop_orientation: bool = True
    # True: each candidate also scores how well it matches the instruction's words, logsumexp_i of
    # (u_k W_g)(w_i W_h)^T minus log |X|, added to its logit (a deviation; docs/models.md)
    candidate_words: bool = False
    # True: the action query also reads tanh(m_t) c_text, with m_t how strongly the panorama holds
    # what c_text asks the visual attention for (`Attention(strength=True)`), so "turn left at the
    # sofa" can weigh the turn by whether the sofa is here (a deviation; docs/models.md). The seq2seq
    # ablation has no text-queried visual attention and ignores it
    landmark_gate: bool = False

    @property
    def input_dim(self) -> int:
        return K.input_dim(self.feature_dim)


PRECISIONS = ("fp32", "bf16")


def resolve_device(name: str) -> torch.device:
    """A torch device that exists on this machine; ValueError (one line) otherwise."""
    try:
        device = torch.device(name)
    except RuntimeError:
        raise ValueError(f"device {name!r} is not a torch device (e.g. cpu, cuda, cuda:1)") from None
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"device {name!r}: no CUDA device on this machine (use cpu)")
    if device.type == "cuda" and device.index is not None and device.index >= torch.cuda.device_count():
        raise ValueError(f"device {name!r}: this machine has {torch.cuda.device_count()} CUDA device(s)")
    if device.type not in ("cpu", "cuda"):
        raise ValueError(f"device {name!r}: only cpu and cuda are supported")
    return device


def native_bf16(device: torch.device | str) -> bool:
    """Whether the hardware runs bf16 matmuls natively: CUDA with bf16 support, a CPU with AMX or
    AVX512-BF16."""
    device = torch.device(device)
    if device.type == "cuda":
        return torch.cuda.is_bf16_supported()
    return any(getattr(torch.cpu, probe, lambda: False)() for probe in
               ("_is_amx_tile_supported", "_is_avx512_bf16_supported"))


def resolve_precision(name: str, device: torch.device | str) -> str:
    """`auto` -> bf16 where the hardware runs bf16 natively (`native_bf16`), else fp32; `fp32` as
    given; `bf16` as given where it is native, else ValueError (one line): oneDNN has no bf16 LSTM
    on a CPU without those units, so the instruction LSTM would fail mid-run."""
    if name != "auto":
        autocast(device, name)  # validates the name
        if name == "bf16" and not native_bf16(device):
            raise ValueError(f"precision bf16: device {torch.device(device)} has no native bf16 "
                             "(a CPU needs AMX or AVX512-BF16); use fp32 or auto")
        return name
    return "bf16" if native_bf16(device) else "fp32"


def autocast(device: torch.device | str, precision: str):
    """The autocast context of a precision: bf16 runs matmuls (and the instruction LSTM) in bfloat16
    on CPU matrix units or CUDA tensor cores, keeping parameters, softmaxes and states in fp32."""
    if precision not in PRECISIONS:
        raise ValueError(f"precision {precision!r} is not one of {PRECISIONS}")
    return torch.autocast(torch.device(device).type, dtype=torch.bfloat16, enabled=precision == "bf16")


def compute_dtype(x: torch.Tensor) -> torch.dtype:
    """The dtype matmuls run in on x's device: autocast's lower precision when it is on, else fp32
    (the parameters' dtype)."""
    if torch.is_autocast_enabled(x.device.type):
        return torch.get_autocast_dtype(x.device.type)
    return torch.float32


_MASK_TABLES: dict[tuple[torch.dtype, torch.device], torch.Tensor] = {}


def _mask_table(dtype: torch.dtype, device: torch.device) -> torch.Tensor:
    """[256, 8]: the eight bits of each byte value as inverted-dropout multipliers {0, 2}."""
    key = (dtype, device)
    if key not in _MASK_TABLES:
        bits = torch.tensor([1, 2, 4, 8, 16, 32, 64, 128])
        _MASK_TABLES[key] = (((torch.arange(256)[:, None] & bits) != 0) * 2).to(dtype=dtype, device=device)
    return _MASK_TABLES[key]


DROP_LEVELS = 65536  # other p: each element's keep test is one 16-bit draw, so p counts in 1/65536ths


class Dropout(nn.Module):
    """Inverted dropout. At p = 0.5 each mask bit is one random bit: 64 bits come from one int64 draw
    and a byte -> 8 multipliers table expands them, the same Bernoulli(0.5) distribution as
    `nn.Dropout` at a fraction of `bernoulli_`'s cost on CPU (docs/models.md). Any other p: each
    element keeps with one 16-bit draw >= p rounded to 1/65536 (0.2 drops 13107/65536 = 0.19999695),
    scaled by 1 / (1 - that p); four elements per int64 draw, forward and backward 1.1-1.8x faster
    than `F.dropout` on CPU (bench/bench_dropout.py)."""

    def __init__(self, p: float) -> None:
        super().__init__()
        if not 0.0 <= p < 1.0:
            raise ValueError(f"dropout p must be in [0, 1), got {p}")
        self.p = p
        self.level = round(p * DROP_LEVELS)  # draws below this many of the 65536 values drop

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not self.training or self.p == 0.0:
            return x
        n = x.numel()
        if self.p != 0.5:
            draws = torch.randint(-2**63, 2**63 - 1, ((n + 3) // 4,), dtype=torch.int64, device=x.device)
            u = draws.view(torch.int16)[:n].view(x.shape)  # uniform over -32768..32767
            scale = torch.tensor(DROP_LEVELS / (DROP_LEVELS - self.level), dtype=x.dtype, device=x.device)
            return x * torch.where(u >= self.level - DROP_LEVELS // 2, scale, torch.zeros_like(scale))
        draws = torch.randint(-2**63, 2**63 - 1, ((n + 63) // 64,), dtype=torch.int64, device=x.device)
        mask = torch.index_select(_mask_table(x.dtype, x.device), 0, draws.view(torch.uint8).int())
        return x * mask.view(-1)[:n].view(x.shape)

    def extra_repr(self) -> str:
        return f"p={self.p}"


def best_match(scores: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
    """scores [B, M, N] (masked items already -inf), mask [B, N] or None -> [B, M]: a soft maximum over
    the valid items, logsumexp_j s_j - log |valid|, 0 where every valid item scores 0."""
    n = mask.sum(1).clamp(min=1).float()[:, None] if mask is not None else scores.new_tensor(float(scores.shape[2]))
    return torch.logsumexp(scores, 2) - torch.log(n)


class Attention(nn.Module):
    """attention(q, X) = sum_j softmax(q W_q (x_j W_x)^T) x_j, masked."""

    def __init__(self, query_dim: int, context_dim: int, inner_dim: int) -> None:
        super().__init__()
        self.w_q = nn.Linear(query_dim, inner_dim, bias=False)
        self.w_x = nn.Linear(context_dim, inner_dim, bias=False)

    def forward(self, query: torch.Tensor, context: torch.Tensor, mask: torch.Tensor | None = None,
                keys: torch.Tensor | None = None, strength: bool = False) -> tuple[torch.Tensor, ...]:
        """query [B, Q] or [B, M, Q] (M queries of the same context), context [B, N, C], mask [B, N]
        (True = valid) -> ([B, C] or [B, M, C], weights [B, N] or [B, M, N]). `keys` is `context @ W_x`
        when the caller has it cached. With `strength`, a third value [B] or [B, M]: how well the best
        items match the query, logsumexp_j of the scores minus log N (0 where every item scores the
        same), which the softmax weights cannot show."""
        keys = self.w_x(context) if keys is None else keys
        single = query.dim() == 2
        q = self.w_q(query)
        if single:  # keys @ q: measured faster than q @ keys^T for one query
            scores = torch.bmm(keys.to(q.dtype), q.unsqueeze(2)).transpose(1, 2).float()  # [B, 1, N]
        else:
            scores = torch.bmm(q, keys.transpose(1, 2).to(q.dtype)).float()  # [B, M, N]
        if mask is not None:
            scores = scores.masked_fill(~mask[:, None, :], float("-inf"))
        weights = torch.softmax(scores, dim=2)
        out = torch.bmm(weights.to(context.dtype), context)
        result = (out.squeeze(1), weights.squeeze(1)) if single else (out, weights)
        if not strength:
            return result
        match = best_match(scores, mask)  # [B, M]
        return (*result, match.squeeze(1) if single else match)


class EncodedInstruction(NamedTuple):
    """{w_i} [B, L, H], their mask [B, L] (True = a word), and the textual keys {w_i} W_x [B, L, A]."""

    words: torch.Tensor
    mask: torch.Tensor
    keys: torch.Tensor

    def expand(self, n: int) -> EncodedInstruction:
        """A batch of one repeated n times (beam search)."""
        return EncodedInstruction(self.words.expand(n, -1, -1), self.mask.expand(n, -1), self.keys.expand(n, -1, -1))


class PanoramaKeys(NamedTuple):
    """The attention keys of panoramas [B, T, 36, D+128]: the history attention's [B, T, 36, A_h] and,
    in the cross-modal navigator, the visual attention's [B, T, 36, A_v] (else None). They depend on
    the views alone, so a caller that sees a view again with the same weights and no dropout may pass
    them in (`Navigator.panorama_keys`; rcm_core.panorama_keys caches them for an evaluation)."""

    history: torch.Tensor
    visual: torch.Tensor | None


class Walk(NamedTuple):
    """A walk's history side (`Navigator.walk_sequence`): the dropped-out panoramas [B, T, 36, D+128],
    the history contexts v_t [B, T, D+128], h_t [B, T, H], h before the first step [B, H], the state
    after the last, c_text [B, T, H] when the recurrence read it (`text_feedback`), else None, and
    the visual attention's keys [B, T, 36, A_v] when the caller passed them (else `score_walk`
    computes them)."""

    pano: torch.Tensor
    v_t: torch.Tensor
    h_t: torch.Tensor
    h_start: torch.Tensor
    state: tuple[torch.Tensor, ...]
    c_text: torch.Tensor | None
    visual_keys: torch.Tensor | None = None


class InstructionEncoder(nn.Module):
    """Word embedding (300) + LSTM (512) over the instruction: {w_i}."""

    def __init__(self, vocab_size: int, embedding_dim: int, hidden: int, dropout: float) -> None:
        super().__init__()
        self.embedding = nn.Embedding(vocab_size, embedding_dim, padding_idx=PAD)
        self.lstm = nn.LSTM(embedding_dim, hidden, batch_first=True)
        self.drop = Dropout(dropout)

    def forward(self, tokens: torch.Tensor, lengths: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        mask = torch.arange(tokens.shape[1], device=tokens.device)[None, :] < lengths.to(tokens.device)[:, None]
        return self.drop(lstm_by_length(self.lstm, self.drop(self.embedding(tokens)), lengths)), mask


def lstm_by_length(lstm: nn.LSTM, x: torch.Tensor, lengths: torch.Tensor, segments: int = 4) -> torch.Tensor:
    """A batch-first one-layer LSTM over padded sequences x [B, L, E] -> outputs [B, L, H] (unspecified
    after each sequence's end: callers mask them). A forward LSTM's outputs at the valid positions do not depend on what
    follows, so the run is cut in time at the batch's length quartiles and each later segment runs only
    the sequences still going, from their state: the cost follows the lengths, not B x the longest.
    (`pack_padded_sequence` does the same per time step, but its backward fills a full-size zero
    gradient for every step.)"""
    b, length = x.shape[:2]
    lengths = lengths.to(x.device)
    order = torch.argsort(lengths, descending=True, stable=True)
    sorted_len = lengths[order].tolist()
    xs = x.index_select(0, order)  # index_select: its backward is a cheap index_add
    cuts = sorted({int(sorted_len[min(b - 1, (b * q) // segments)]) for q in range(1, segments)} | {0})
    cuts = [c for c in cuts if c < length] + [length]
    # (start, end, rows still running = a prefix of the sorted batch) per segment
    segs = [(start, end, sum(1 for n_tok in sorted_len if n_tok > start)) for start, end in zip(cuts, cuts[1:])]
    if sum((end - start) * n for start, end, n in segs) > 0.75 * b * length:
        segs = [(0, length, b)]  # similar lengths (a length-sorted chunk): one call costs less than the cuts
    pieces, state = [], None
    bf16 = compute_dtype(x) == torch.bfloat16
    for start, end, n in segs:
        # oneDNN's bf16 LSTM is several times slower at some batch sizes (79: 44 ms, 80: 12 ms for 35
        # steps, measured): run a multiple of 16 rows, the extra ones zeros (in fp32 there is no such
        # cliff, and a single instruction, the node's case, would run 16 times the work)
        rows = -(-n // 16) * 16 if bf16 else n
        seg = F.pad(xs[:n, start:end], (0, 0, 0, 0, 0, rows - n))
        if state is not None:
            state = tuple(F.pad(s[:, :n], (0, 0, 0, rows - n)) for s in state)
        out, state = lstm(seg, state)
        out = out[:n]
        pieces.append(F.pad(out, (0, 0, 0, 0, 0, b - n)))  # rows of finished sequences: zeros
    return torch.cat(pieces, 1).index_select(0, torch.argsort(order))


class CellWeights(NamedTuple):
    """The trajectory LSTM's input weight split by input (v_t | a_{t-1} | what is read back, if any)
    and its bias, in one dtype."""

    w_v: torch.Tensor
    w_a: torch.Tensor
    bias: torch.Tensor
    w_r: torch.Tensor | None = None


# read(h_{t-1}, h_t) -> the context the next step's LSTM input gets back ([B, R]), and its share of
# the gates of the next step are computed from it
Reader = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]


class TrajectoryCell(nn.Module):
    """History context: v_t = attention(h_{t-1}, panorama); h_t = LSTM([v_t, a_{t-1}], h_{t-1}).

    The LSTM cell (an `nn.LSTMCell`'s parameters) is computed as linears plus an fp32 state update, so
    its matmuls follow autocast; over a sequence, the panorama keys and the a_{t-1} share of the input
    projection are computed for all steps at once, and only the h-dependent part runs step by step."""

    def __init__(self, input_dim: int, hidden: int, attention_dim: int, dropout: float, read_dim: int = 0) -> None:
        super().__init__()
        self.hidden = hidden
        self.input_dim = input_dim
        self.read_dim = read_dim  # > 0: the LSTM input also gets a context read back from the last step
        self.history_attention = Attention(hidden, input_dim, attention_dim)
        self.lstm = nn.LSTMCell(2 * input_dim + read_dim, hidden)
        self.drop = Dropout(dropout)

    def init_state(self, batch: int, device: torch.device) -> tuple[torch.Tensor, ...]:
        """(h, c), and the context read back (zeros at the start) when `read_dim` > 0."""
        z = torch.zeros(batch, self.hidden, device=device)
        if self.read_dim:
            return z, z.clone(), torch.zeros(batch, self.read_dim, device=device)
        return z, z.clone()

    def split_weights(self, dtype: torch.dtype) -> CellWeights:
        """The LSTM's input weight split into its v_t and a_{t-1} columns, in `dtype`. Split once per
        rollout or sequence: autocast does not cache casts of a slice, and each slice's backward builds
        a full-size gradient."""
        d = self.input_dim
        w = self.lstm.weight_ih
        w_r = w[:, 2 * d:].to(dtype) if self.read_dim else None
        return CellWeights(w[:, :d].to(dtype), w[:, d:2 * d].to(dtype), self.lstm.bias_ih.to(dtype), w_r)

    def sequence(self, panoramas: torch.Tensor, prev_actions: torch.Tensor, state: tuple[torch.Tensor, ...],
                 active: torch.Tensor | None = None, weights: CellWeights | None = None, read: Reader | None = None,
                 keys: torch.Tensor | None = None
                 ) -> tuple[torch.Tensor, torch.Tensor, tuple[torch.Tensor, ...], torch.Tensor | None]:
        """panoramas [B, T, 36, D+128], prev_actions [B, T, D+128] (a_{t-1}) -> (v_t [B, T, D+128],
        h_t [B, T, H], the final state, what `read` returned at each step [B, T, R] or None). Where
        `active` [B, T] is False the state is carried over unchanged (finished trajectories); h_t is
        still reported there. `weights`: `split_weights`, when the caller runs many sequences (one
        step each) with the same parameters. With `read_dim` > 0, `read` gives the context the next
        step's LSTM input gets back (state[2] holds the last one). `keys`: the history attention's
        keys of `panoramas` [B, T, 36, A] when the caller has them (`PanoramaKeys.history`)."""
        if bool(self.read_dim) != (read is not None):
            raise ValueError("a trajectory cell with read_dim > 0 needs `read`, and only such a cell takes one")
        dtype = compute_dtype(panoramas)
        w_v, w_a, bias, w_r = weights if weights is not None else self.split_weights(dtype)
        # Per-step pieces come from unbind, whose backward stacks the steps' gradients once (indexing
        # [:, i] would build and add a full-size gradient per step).
        keys = (self.history_attention.w_x(panoramas) if keys is None else keys).unbind(1)  # T x [B, 36, A]
        prev_gates = F.linear(prev_actions.to(dtype), w_a, bias).unbind(1)  # T x [B, 4H]
        h, c = state[0], state[1]
        back = state[2] if read is not None else None
        v_all, h_all, read_all = [], [], []
        for i, pano in enumerate(panoramas.unbind(1)):
            v_t, _ = self.history_attention(self.drop(h), pano, keys=keys[i])
            gates = F.linear(v_t.to(dtype), w_v) + prev_gates[i] + F.linear(h, self.lstm.weight_hh, self.lstm.bias_hh)
            if back is not None:
                gates = gates + F.linear(back.to(dtype), w_r)
            gi, gf, gg, go = gates.float().chunk(4, 1)
            c_new = torch.sigmoid(gf) * c + torch.sigmoid(gi) * torch.tanh(gg)
            h_new = torch.sigmoid(go) * torch.tanh(c_new)
            keep = active[:, i, None] if active is not None else None
            if read is not None:
                got = read(h, h_new)
                read_all.append(got)
                back = got if keep is None else torch.where(keep, got, back)
            if keep is not None:
                h, c = torch.where(keep, h_new, h), torch.where(keep, c_new, c)
            else:
                h, c = h_new, c_new
            v_all.append(v_t)
            h_all.append(h_new)
        final = (h, c) if back is None else (h, c, back)
        reads = torch.stack(read_all, 1) if read_all else None
        return torch.stack(v_all, 1), torch.stack(h_all, 1), final, reads


class Navigator(nn.Module):
    """pi(a_t | s_t): the reasoning navigator (cross_modal=True) or the seq2seq ablation."""

    def __init__(self, cfg: NavigatorConfig) -> None:
        super().__init__()
        self.cfg = cfg
        d = cfg.input_dim
        self.encoder = InstructionEncoder(cfg.vocab_size, cfg.embedding_dim, cfg.language_hidden, cfg.dropout)
        self.trajectory = TrajectoryCell(d, cfg.trajectory_hidden, cfg.history_attention_dim, cfg.dropout,
                                         cfg.language_hidden if cfg.text_feedback else 0)
        text_query = cfg.trajectory_hidden
        self.text_attention = Attention(text_query, cfg.language_hidden, cfg.text_attention_dim)
        # cross-modal: c_text queries the panorama; seq2seq: the history context is reused as is
        self.visual_attention = Attention(cfg.language_hidden, d, cfg.visual_attention_dim) if cfg.cross_modal else None
        self.gated = cfg.landmark_gate and cfg.cross_modal
        contexts = cfg.trajectory_hidden + cfg.language_hidden + d + (cfg.language_hidden if self.gated else 0)
        self.w_m = nn.Linear(contexts, cfg.action_hidden) if cfg.action_hidden else None
        self.w_c = nn.Linear(cfg.action_hidden or contexts, cfg.action_dim, bias=False)
        self.w_u = nn.Linear(d, cfg.action_dim, bias=False)
        if cfg.candidate_words:
            self.w_g = nn.Linear(d, cfg.action_dim, bias=False)
            self.w_h = nn.Linear(cfg.language_hidden, cfg.action_dim, bias=False)
        self.drop = Dropout(cfg.dropout)

    def drop_views(self, x: torch.Tensor) -> torch.Tensor:
        """Dropout on views or candidates [..., D+128]: all of it, or with `drop_orientation=False` the
        image features only."""
        if self.cfg.drop_orientation or not self.training:
            return self.drop(x)
        d = self.cfg.feature_dim
        return torch.cat([self.drop(x[..., :d]), x[..., d:]], -1)

    def encode(self, tokens: torch.Tensor, lengths: torch.Tensor) -> EncodedInstruction:
        words, mask = self.encoder(tokens, lengths)
        return EncodedInstruction(words, mask, self.text_attention.w_x(words))  # keys once per instruction

    def init_state(self, batch: int, device: torch.device) -> tuple[torch.Tensor, ...]:
        """The recurrent state: (h, c), plus the last textual context with `text_feedback`. Callers
        treat it as a tuple of [B, ...] tensors (select, concatenate rows)."""
        return self.trajectory.init_state(batch, device)

    def step(self, instruction: EncodedInstruction, panorama: torch.Tensor, candidates: torch.Tensor,
             cand_mask: torch.Tensor, prev_action: torch.Tensor, state: tuple[torch.Tensor, ...],
             weights: CellWeights | None = None, keys: PanoramaKeys | None = None
             ) -> tuple[torch.Tensor, tuple[torch.Tensor, ...]]:
        """One decision. panorama [B, 36, D+128], candidates [B, K, D+128] (0 = STOP) -> logits [B, K] (fp32).
        A rollout passes `weights` (`self.trajectory.split_weights`) to split the LSTM weight once, and
        may pass the panorama's `keys` ([B, 36, A] each) when it has them cached."""
        if keys is not None:
            keys = PanoramaKeys(*(None if k is None else k[:, None] for k in keys))
        logits, state = self.decide_sequence(instruction, panorama[:, None], candidates[:, None], cand_mask[:, None],
                                             prev_action[:, None], state, weights, keys)
        return logits[:, 0], state

    def decide_sequence(self, instruction: EncodedInstruction, panoramas: torch.Tensor, candidates: torch.Tensor,
                        cand_mask: torch.Tensor, prev_actions: torch.Tensor,
                        state: tuple[torch.Tensor, ...] | None = None, weights: CellWeights | None = None,
                        keys: PanoramaKeys | None = None) -> tuple[torch.Tensor, tuple[torch.Tensor, ...]]:
        """T decisions whose previous actions are known in advance: panoramas [B, T, 36, D+128],
        candidates [B, T, K, D+128], cand_mask [B, T, K], prev_actions [B, T, D+128] (a_{t-1}; zeros at
        the start) -> (logits [B, T, K] in fp32, the state after the last step). `walk_sequence` then
        `score_walk`, in this order (the dropout masks are drawn in it)."""
        walk = self.walk_sequence(panoramas, prev_actions, state, weights, instruction, keys)
        return self.score_walk(instruction, walk, candidates, cand_mask), walk.state

    def panorama_keys(self, panoramas: torch.Tensor) -> PanoramaKeys:
        """The attention keys of panoramas [B, T, 36, D+128], as `walk_sequence` and `score_walk`
        compute them (after the views' dropout, so the same only in evaluation mode)."""
        pano = self.drop_views(panoramas.to(compute_dtype(panoramas)))
        visual = self.visual_attention.w_x(pano) if self.visual_attention is not None else None
        return PanoramaKeys(self.trajectory.history_attention.w_x(pano), visual)

    def walk_sequence(self, panoramas: torch.Tensor, prev_actions: torch.Tensor,
                      state: tuple[torch.Tensor, ...] | None = None, weights: CellWeights | None = None,
                      instruction: EncodedInstruction | None = None, keys: PanoramaKeys | None = None) -> Walk:
        """The trajectory LSTM's recurrence over T steps (the history context), which reads no words
        unless `text_feedback` (then `instruction` is needed): so one walk can be scored under several
        instructions (`score_walk`; supervised.names_contrast). `keys`: `panorama_keys(panoramas)`,
        when the caller has them (evaluation mode only: they skip the views' dropout)."""
        if keys is not None and self.training and self.drop.p > 0:
            raise ValueError("cached panorama keys skip the views' dropout: pass them in evaluation mode only")
        b = panoramas.shape[0]
        dtype = compute_dtype(panoramas)
        # cast once (the views feed two key projections and two weighted sums), then drop out
        pano = self.drop_views(panoramas.to(dtype))
        state = state if state is not None else self.init_state(b, panoramas.device)
        h_start = state[0]
        read = None
        if self.cfg.text_feedback:  # c_text is computed inside the recurrence, which reads it back
            if instruction is None:
                raise ValueError("a navigator with text_feedback reads the words inside its recurrence")
            words, word_mask, text_keys = instruction

            def read(h_prev: torch.Tensor, h_now: torch.Tensor) -> torch.Tensor:
                query = h_now if self.cfg.cross_modal else h_prev
                return self.text_attention(self.drop(query), words, word_mask, keys=text_keys)[0]
        v_t, h_t, state, c_text = self.trajectory.sequence(pano, prev_actions, state, weights=weights, read=read,
                                                           keys=None if keys is None else keys.history)
        return Walk(pano, v_t, h_t, h_start, state, c_text, None if keys is None else keys.visual)

    def score_walk(self, instruction: EncodedInstruction, walk: Walk, candidates: torch.Tensor,
                   cand_mask: torch.Tensor) -> torch.Tensor:
        """The textual and visual contexts of a walk under `instruction`, and the bilinear scores of
        its candidates [B, T, K, D+128] -> logits [B, T, K] in fp32 (-inf where cand_mask is False)."""
        words, word_mask, text_keys = instruction
        pano, h_t, c_text = walk.pano, walk.h_t, walk.c_text
        b, t, views, d = pano.shape
        dtype = pano.dtype
        if self.cfg.cross_modal:
            if c_text is None:  # h_t does not depend on c_text: all T steps at once
                c_text, _ = self.text_attention(self.drop(h_t), words, word_mask, keys=text_keys)  # [B, T, H]
            cached = None if walk.visual_keys is None else walk.visual_keys.reshape(b * t, views, -1)
            seen = self.visual_attention(c_text.reshape(b * t, -1), pano.reshape(b * t, views, d), keys=cached,
                                         strength=self.gated)
            c_vis = seen[0].view(b, t, d)
        else:  # seq2seq: h_{t-1} queries the words; the history context is the visual context
            if c_text is None:
                h_prev = torch.cat([walk.h_start[:, None], h_t[:, :-1]], 1)
                c_text, _ = self.text_attention(self.drop(h_prev), words, word_mask, keys=text_keys)
            c_vis = walk.v_t
        parts = [h_t.to(dtype), c_text.to(dtype), c_vis.to(dtype)]
        if self.gated:  # the textual context again, weighed by how strongly the panorama holds what it asks for
            parts.append((torch.tanh(seen[2]).view(b, t, 1) * c_text).to(dtype))
        contexts = torch.cat(parts, dim=2)
        if self.w_m is not None:
            contexts = torch.tanh(self.w_m(self.drop(contexts)))
        query = self.w_c(self.drop(contexts))  # [B, T, A]
        cands = self.drop_views(candidates.to(dtype))
        keys = self.w_u(cands)  # [B, T, K, A]
        logits = torch.matmul(keys, query.unsqueeze(3).to(keys.dtype)).squeeze(3).float()
        if self.cfg.candidate_words:
            logits = logits + self.candidate_word_match(cands, words, word_mask)
        return logits.masked_fill(~cand_mask, float("-inf"))

    def candidate_word_match(self, cands: torch.Tensor, words: torch.Tensor, word_mask: torch.Tensor) -> torch.Tensor:
        """[B, T, K] fp32: how well each candidate matches any word, logsumexp_i s_ki - log |X| with
        s_ki = (u_k W_g)(w_i W_h)^T / sqrt(A): a candidate whose view shows something the instruction
        names scores higher, wherever in the instruction the name is."""
        b, t, k, _ = cands.shape
        g = self.w_g(cands).reshape(b, t * k, -1)  # [B, T*K, A]
        h = self.w_h(self.drop(words.to(g.dtype)))  # [B, L, A]
        s = torch.bmm(g, h.transpose(1, 2)).float() / math.sqrt(g.shape[-1])  # [B, T*K, L]
        s = s.masked_fill(~word_mask[:, None, :], float("-inf"))
        return best_match(s, word_mask).view(b, t, k)
