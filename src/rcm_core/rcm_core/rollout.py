"""Running a navigator in an environment: batched rollouts for training and evaluation, and the one
conversion of an observation into the navigator's input tensors. Owns the feedback modes (teacher
forcing, sampling, greedy, replay of stored actions) and what a rollout records for the losses and
for the matching critic.
"""

from __future__ import annotations

import weakref
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import torch

from .conventions import EVAL_CHUNK, STOP
from .env import BatchObservation, PanoramicEnv
from .env_dropout import apply_masks
from .model import EncodedInstruction, Navigator, autocast, compute_dtype
from .panorama_keys import PanoramaKeyCache
from .vocabulary import Vocabulary

COMPACT_AT = 0.75  # without gradients, finished episodes leave the batch once this share of it still runs
MODES = ("teacher", "sample", "greedy", "replay")


_TABLES: dict[tuple[int, torch.dtype], tuple[weakref.ref, torch.Tensor]] = {}


def feature_table(table: np.ndarray, dtype: torch.dtype) -> torch.Tensor:
    """The feature table as a torch tensor in `dtype`: shared with numpy in fp32; a dataset's table
    (more than one row) is converted once per dtype and cached while the table lives, so a batch's
    panoramas are one gather of half the bytes in bf16."""
    if dtype == torch.float32:
        return torch.from_numpy(table)
    if len(table) <= 1:
        return torch.from_numpy(table).to(dtype)
    key = (id(table), dtype)
    hit = _TABLES.get(key)
    if hit is None or hit[0]() is not table:
        for stale in [k for k, (ref, _) in _TABLES.items() if ref() is None]:
            del _TABLES[stale]
        hit = _TABLES[key] = (weakref.ref(table), torch.from_numpy(table).to(dtype))
    return hit[1]


def observation_tensors(obs: BatchObservation, device: torch.device, dtype: torch.dtype = torch.float32,
                        out: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The navigator's inputs from an observation, for the trainer's rollouts and the node's decider alike:
    (panorama with view orientation [B, 36, D+128], candidates [B, K, D+128], candidate mask [B, K]),
    the features in `dtype` (the matmuls' dtype: each is converted once, on the way in); the panorama
    is written into `out` [B, 36, D+128] when given (a slice of a sequence buffer)."""
    b, views, orient = obs.view_orient.shape
    d = obs.table.shape[2]
    pano = torch.empty(b, views, d + orient, dtype=dtype) if out is None else out
    pano[:, :, :d] = feature_table(obs.table, dtype).index_select(0, torch.from_numpy(obs.rows))
    pano[:, :, d:] = torch.from_numpy(obs.view_orient)
    cand = torch.from_numpy(obs.cand_feat).to(dtype)
    return pano.to(device), cand.to(device), torch.from_numpy(obs.cand_mask).to(device)


@dataclass
class Rollout:
    """Per decision t (rows) and episode b (columns)."""

    log_prob: list[torch.Tensor] = field(default_factory=list)  # [B] log pi(a_t | s_t) of the action taken
    # [B] -log pi(a*_t | s_t): the teacher's (or replayed) action at the states visited (0 without a
    # goal); sampled and greedy rollouts record it when gradients are on (student forcing)
    target_nll: list[torch.Tensor] = field(default_factory=list)
    entropy: list[torch.Tensor] = field(default_factory=list)
    active: list[np.ndarray] = field(default_factory=list)  # [B] bool: the episode was still running
    actions: list[np.ndarray] = field(default_factory=list)
    distance: list[np.ndarray] = field(default_factory=list)  # [B] distance to goal before each decision
    final_distance: np.ndarray | None = None
    critic_panoramas: list[torch.Tensor] = field(default_factory=list)  # [B, 36, D+128] per decision
    critic_actions: list[torch.Tensor] = field(default_factory=list)  # [B, D+128] feature of the action taken
    states: list[torch.Tensor] = field(default_factory=list)  # [B, H] h_t behind each decision (record_states)
    # [B, T] log pi(a_t | s_t) of the same actions, decided again under the `contrast` instructions
    contrast_log_prob: torch.Tensor | None = None
    results: list[dict] = field(default_factory=list)

    def active_mask(self) -> torch.Tensor:
        return torch.from_numpy(np.stack(self.active)).float()  # [T, B]

    def critic_inputs(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(panoramas [B, T, 36, D+128], actions [B, T, D+128], steps [B]) of the trajectories taken."""
        steps = torch.from_numpy(np.stack(self.active).sum(0)).long()
        return torch.stack(self.critic_panoramas, 1), torch.stack(self.critic_actions, 1), steps

    def action_sequences(self) -> list[list[int]]:
        acts, act = np.stack(self.actions), np.stack(self.active)
        return [[int(a) for a, on in zip(acts[:, b], act[:, b]) if on] for b in range(acts.shape[1])]


class NavigatorAgent:
    """A navigator with its vocabulary; encodes instructions and decides, batched."""

    def __init__(self, policy: Navigator, vocab: Vocabulary, device: torch.device | str = "cpu",
                 precision: str = "fp32") -> None:
        self.policy, self.vocab, self.device = policy, vocab, torch.device(device)
        self.precision = precision
        autocast(self.device, precision)  # validates the name

    def encode(self, instructions: list[str]) -> EncodedInstruction:
        """The instructions encoded, one row each. Without gradients and in evaluation mode, a batch that
        repeats instructions (SIL's and the critic check's samples: each instruction ten times) encodes
        each once and repeats the rows: the LSTM's and the keys' rows do not depend on which other rows
        share the call, and the longest instruction, which sets the padding, is among them."""
        first = dict.fromkeys(instructions)
        if torch.is_grad_enabled() or self.policy.training or len(first) == len(instructions):
            tokens, lengths = self.vocab.batch(instructions)
            return self.policy.encode(torch.from_numpy(tokens).to(self.device), torch.from_numpy(lengths))
        row = {text: i for i, text in enumerate(first)}
        once = self.encode(list(first))
        index = torch.tensor([row[text] for text in instructions], dtype=torch.long, device=self.device)
        return EncodedInstruction(*(x.index_select(0, index) for x in once))

    def rollout_all(self, env: PanoramicEnv, episodes: list, mode: str = "greedy",
                    generator: torch.Generator | None = None, chunk: int = EVAL_CHUNK,
                    cache_keys: bool = True, key_cache: PanoramaKeyCache | None = None) -> list[dict]:
        """The R2R results of every episode, in the given order (evaluation). Episodes run in chunks of
        similar instruction length, so each chunk's padding, and with it the instruction LSTM's and the
        textual attention's work, follows its own longest instruction. Without gradients and in
        evaluation mode, the panoramas' attention keys are computed once per state over all chunks
        (rcm_core.panorama_keys; `cache_keys=False` computes them at every decision, the same figures);
        `key_cache` continues a caller's cache (several walks of one navigator in the same houses)."""
        lengths = [len(self.vocab.encode(e.instruction)) for e in episodes]
        order = sorted(range(len(episodes)), key=lambda i: lengths[i])
        results: list[dict] = [{}] * len(episodes)
        cached = (cache_keys and mode in ("sample", "greedy") and not torch.is_grad_enabled()
                  and not self.policy.training)
        cache = (key_cache if key_cache is not None else PanoramaKeyCache(self.policy)) if cached else None
        for start in range(0, len(order), chunk):
            picked = order[start:start + chunk]
            ro = self.rollout(env, [episodes[i] for i in picked], mode, generator=generator, key_cache=cache)
            for i, result in zip(picked, ro.results):
                results[i] = result
        return results

    def rollout(self, env: PanoramicEnv, episodes: list, mode: str = "greedy",
                replay: list[list[int]] | None = None, generator: torch.Generator | None = None,
                record_critic: bool = False, temperature: float = 1.0, record_states: bool = False,
                feature_masks: torch.Tensor | None = None, contrast: list[str] | None = None,
                key_cache: PanoramaKeyCache | None = None) -> Rollout:
        """Run `episodes` to their end; the forward pass runs in `precision` (backward outside it).
        Greedy and sampled rollouts decide step by step and drop finished episodes from the batch the
        navigator runs on; teacher forcing and replay decide all steps at once. A sampled rollout draws
        from softmax(logits / `temperature`); what it records is log pi of the policy itself.
        `record_states` keeps h_t of every step-by-step decision, detached (a learned value baseline reads it).
        `feature_masks` [B, D] multiplies the image channels of episode b's views and candidates (and so
        of its previous action) by row b (environmental dropout in training; rcm_core.env_dropout); the
        critic's records stay unmasked. `contrast` (teacher forcing or replay): one instruction per
        episode under which the same walk is decided again, with the same dropout masks past the
        instruction encoder (`Rollout.contrast_log_prob`; supervised.names_contrast). `key_cache` (a
        greedy or sampled rollout in evaluation mode, without feature masks) supplies the panoramas'
        attention keys of states it has met."""
        if not temperature > 0:
            raise ValueError(f"temperature must be > 0, got {temperature}")
        if contrast is not None and (mode not in ("teacher", "replay") or len(contrast) != len(episodes)):
            raise ValueError("contrast needs teacher forcing or replay and one instruction per episode")
        if key_cache is not None and (mode not in ("sample", "greedy") or feature_masks is not None
                                      or key_cache.policy is not self.policy or self.policy.training):
            raise ValueError("a key cache needs a step-by-step rollout of its own navigator in evaluation mode "
                             "without feature masks")
        with autocast(self.device, self.precision):
            return self._rollout(env, episodes, mode, replay, generator, record_critic, temperature, record_states,
                                 feature_masks, contrast, key_cache)

    def _rollout(self, env: PanoramicEnv, episodes: list, mode: str, replay: list[list[int]] | None,
                 generator: torch.Generator | None, record_critic: bool, temperature: float = 1.0,
                 record_states: bool = False, feature_masks: torch.Tensor | None = None,
                 contrast: list[str] | None = None, key_cache: PanoramaKeyCache | None = None) -> Rollout:
        if mode not in MODES:
            raise ValueError(f"unknown mode {mode!r}; expected one of {MODES}")
        if record_states and mode not in ("sample", "greedy"):
            raise ValueError("record_states needs a step-by-step rollout (sample or greedy)")
        if mode in ("teacher", "replay"):
            return self._rollout_known_actions(env, episodes, mode, replay, record_critic, feature_masks, contrast)
        obs = env.reset(episodes)
        instruction = self.encode([e.instruction for e in episodes])
        dtype = compute_dtype(instruction.words)
        weights = self.policy.trajectory.split_weights(dtype)  # once per rollout, not per step
        b = len(episodes)
        rows = None  # the batch rows the navigator still decides for (None: all)
        # Without gradients, finished episodes leave the batch once a quarter of it has finished
        # (evaluation +13 %, measured); with gradients the gathers' backward costs more than it saves.
        compact = not torch.is_grad_enabled()
        state = self.policy.init_state(b, self.device)
        prev = torch.zeros(b, self.policy.cfg.input_dim, dtype=dtype, device=self.device)
        out = Rollout()
        for _ in range(env.max_steps + 1):
            active = ~obs.done
            if compact:
                running = torch.from_numpy(active).to(self.device)
                running = running if rows is None else running[rows]
                if int(running.sum()) <= COMPACT_AT * len(running):  # drop finished episodes from the batch
                    rows = running.nonzero().squeeze(1) if rows is None else rows[running]
                    state, prev = tuple(s[running] for s in state), prev[running]
                    instruction = EncodedInstruction(*(x[running] for x in instruction))
            pano, cand, mask = observation_tensors(obs, self.device, dtype)
            seen_pano, seen_cand = pano, cand
            if feature_masks is not None:
                seen_pano, seen_cand = apply_masks(pano, feature_masks), apply_masks(cand, feature_masks)
            sub = ((seen_pano, seen_cand, mask) if rows is None
                   else (seen_pano[rows], seen_cand[rows], mask[rows]))
            keys = None
            if key_cache is not None:
                at = np.arange(b) if rows is None else rows.cpu().numpy()
                keys = key_cache.keys(obs.table, obs.rows[at], obs.heading[at], obs.elevation[at], sub[0])
            logits, state = self.policy.step(instruction, *sub, prev, state, weights, keys)
            logp = torch.log_softmax(logits, 1)
            if mode == "sample":
                draw = logp.exp() if temperature == 1.0 else torch.softmax(logits.float() / temperature, 1)
                choice = torch.multinomial(draw, 1, generator=generator).squeeze(1)
            else:
                choice = logits.argmax(1)
            taken = logp.gather(1, choice[:, None]).squeeze(1)
            entropy = -(logp.exp() * logp.masked_fill(~sub[2], 0)).sum(1)
            if rows is not None:  # back to the whole batch (0 for finished episodes: the losses mask them)
                full = torch.zeros(b, device=self.device)
                taken, entropy = full.index_copy(0, rows, taken), full.index_copy(0, rows, entropy)
                action = torch.zeros(b, dtype=torch.long, device=self.device).index_copy(0, rows, choice)
            else:
                action = choice
            if torch.is_grad_enabled():  # -log pi(a*_t | s_t) at the states the policy reached (student forcing)
                teacher = torch.from_numpy(np.maximum(obs.teacher, 0)).to(self.device)
                target = -logp.gather(1, teacher[:, None]).squeeze(1)  # rows is None with gradients
                out.target_nll.append(torch.where(torch.from_numpy(obs.teacher >= 0).to(self.device), target, 0.0))
            if record_states:
                h = state[0].detach().float()
                if rows is not None:
                    h = torch.zeros(b, h.shape[1], device=self.device).index_copy(0, rows, h)
                out.states.append(h)
            out.log_prob.append(taken)
            out.entropy.append(entropy)
            out.active.append(active)
            act_np = np.where(active, action.cpu().numpy(), STOP)
            out.actions.append(act_np)
            out.distance.append(obs.distance.copy())
            prev = sub[1][torch.arange(len(choice), device=self.device), choice]  # a_{t-1}: the chosen candidate
            if record_critic:
                out.critic_panoramas.append(pano.detach())
                out.critic_actions.append(cand[torch.arange(b, device=self.device),
                                               torch.from_numpy(act_np).to(self.device)].detach())
            obs = env.step(act_np)
            if env.all_done:
                break
        out.final_distance = obs.distance.copy()
        out.results = env.results()
        return out

    def _decide_contrast(self, instruction: EncodedInstruction, contrast: EncodedInstruction, pano: torch.Tensor,
                         cand: torch.Tensor, mask: torch.Tensor, prev: torch.Tensor
                         ) -> tuple[torch.Tensor, torch.Tensor]:
        """log pi [B, T, K] of the same walk under `instruction` and under `contrast`, with the same
        dropout masks in both (their shapes do not depend on the words), so the two differ by the words
        alone. The trajectory LSTM reads no words, so its recurrence runs once for both; with
        `text_feedback` it reads them, and the whole walk is decided twice from the same seed."""
        cuda = [self.device.index or 0] if self.device.type == "cuda" else []
        seed = int(torch.randint(0, 2**62, (1,)))

        def seeded(fn: Callable[[], torch.Tensor]) -> torch.Tensor:
            with torch.random.fork_rng(devices=cuda):
                torch.manual_seed(seed)
                return torch.log_softmax(fn(), 2)

        policy = self.policy
        if policy.cfg.text_feedback:
            return tuple(seeded(lambda w=w: policy.decide_sequence(w, pano, cand, mask, prev)[0])
                         for w in (instruction, contrast))
        walk = policy.walk_sequence(pano, prev)
        return tuple(seeded(lambda w=w: policy.score_walk(w, walk, cand, mask)) for w in (instruction, contrast))

    def _rollout_known_actions(self, env: PanoramicEnv, episodes: list, mode: str,
                               replay: list[list[int]] | None, record_critic: bool = False,
                               feature_masks: torch.Tensor | None = None,
                               contrast: list[str] | None = None) -> Rollout:
        """Teacher forcing or replay: the actions do not depend on the policy, so the environment is
        walked first and the navigator then decides all steps in one `decide_sequence` call (the same
        decisions, batched over time). With `contrast` the same inputs are decided a second time
        under those instructions."""
        obs = env.reset(episodes)
        b = len(episodes)
        seen: list[BatchObservation] = []
        actions, active, distance = [], [], []
        for t in range(env.max_steps + 1):
            on = ~obs.done
            if mode == "teacher":
                if (obs.teacher[on] < 0).any():
                    raise ValueError("teacher forcing needs episodes with goals")
                act = np.where(on, obs.teacher, STOP)
            else:
                act = np.array([r[t] if t < len(r) else STOP for r in replay], np.int64)
            seen.append(obs)
            actions.append(act)
            active.append(on)
            distance.append(obs.distance.copy())
            obs = env.step(np.where(on, act, STOP))
            if env.all_done:
                break
        instruction = self.encode([e.instruction for e in episodes])
        dtype = compute_dtype(instruction.words)
        steps = len(seen)
        k = max(o.cand_feat.shape[1] for o in seen)
        width = seen[0].cand_feat.shape[2]
        pano = torch.empty(b, steps, seen[0].view_orient.shape[1], width, dtype=dtype)  # [B, T, 36, F]
        for i, o in enumerate(seen):
            observation_tensors(o, self.device, dtype, out=pano[:, i])
        pano = pano.to(self.device)
        cand = torch.zeros(b, steps, k, width, dtype=dtype)
        mask = torch.zeros(b, steps, k, dtype=torch.bool)
        for i, o in enumerate(seen):
            cand[:, i, :o.cand_feat.shape[1]] = torch.from_numpy(o.cand_feat)
            mask[:, i, :o.cand_mask.shape[1]] = torch.from_numpy(o.cand_mask)
        cand, mask = cand.to(self.device), mask.to(self.device)
        act_t = torch.from_numpy(np.stack(actions, 1)).to(self.device)  # [B, T]
        rows = torch.arange(b, device=self.device)
        prev = torch.zeros(b, steps, width, dtype=dtype, device=self.device)
        for i in range(1, steps):  # a_{t-1}: the candidate chosen at the previous step (zeros for STOP)
            prev[:, i] = cand[rows, i - 1, act_t[:, i - 1]]
        if feature_masks is not None:
            seen_pano, seen_cand, seen_prev = (apply_masks(x, feature_masks) for x in (pano, cand, prev))
        else:
            seen_pano, seen_cand, seen_prev = pano, cand, prev
        out = Rollout()
        if contrast is None:
            logp = torch.log_softmax(self.policy.decide_sequence(instruction, seen_pano, seen_cand, mask,
                                                                 seen_prev)[0], 2)
        else:
            logp, other = self._decide_contrast(instruction, self.encode(contrast), seen_pano, seen_cand, mask,
                                                seen_prev)
            out.contrast_log_prob = other.gather(2, act_t[:, :, None]).squeeze(2)
        taken = logp.gather(2, act_t[:, :, None]).squeeze(2)  # [B, T]
        entropy = -(logp.exp() * logp.masked_fill(~mask, 0)).sum(2)
        for i in range(steps):
            out.log_prob.append(taken[:, i])
            out.target_nll.append(-taken[:, i])
            out.entropy.append(entropy[:, i])
            out.active.append(active[i])
            out.actions.append(actions[i])
            out.distance.append(distance[i])
            if record_critic:
                out.critic_panoramas.append(pano[:, i].detach())
                out.critic_actions.append(cand[rows, i, act_t[:, i]].detach())
        out.final_distance = obs.distance.copy()
        out.results = env.results()
        return out
