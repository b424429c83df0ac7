"""Does the matching critic tell good paths from bad? R_intr of a navigator's own greedy trajectories,
separated by outcome: the ROC AUC of R_intr for success (final distance <= 3 m) against failure.

AUC 0.5 is a critic that cannot tell them apart; the learning issue asks for >= 0.75 on val_unseen
with the supervised navigator's trajectories. The AUC is the Mann-Whitney statistic (ties count
half), so it needs no plotting library; `roc_points` gives the curve for the plot.

R_intr compares one path with one instruction, and some instructions are easier to predict than
others whatever the path. `auc_contrast` removes that: the score is the per-word log-likelihood of
the instruction under the trajectory walked minus its mean under up to `ALTERNATIVES` other
trajectories of the same house (the navigator's, for the instructions of other paths). It is a diagnostic, not
the reward RL uses. `auc_calibrated` needs no other trajectory: given the instruction prior p(X) (a
speaker trained blind to the path, `critic.blind`), the score is the per-word log-likelihood under
the trajectory walked minus that under the prior, log p(X | tau) / |X| - log p(X) / |X|, a pointwise
mutual information per word.

`reference_wins`: on the episodes the navigator failed, the share where the critic finds the
instruction more likely under the reference path than under the navigator's failed trajectory (a
critic that reads the path should be near 1; one that ignores it, near 0.5; exact ties count as no
win), and the mean absolute gap between the two in nats per word. The same instruction is scored
twice, so only the path decides.

`grounding_gain` asks which words the speaker reads from the path at all: per token, the instruction's
teacher-forced log-likelihood under its own reference path minus under the reference path of an
episode in another house. A speaker that hears only a path's shape gains on "left" and "stop" and
not on room or object names. Against another house's path the gain also counts recognising the house
(in this world a per-house offset of the features tells it); `partner="same_house"` compares with
another path of the same house instead, which leaves only what the path itself shows.

`sil_selection` asks what Self-Supervised Imitation needs: of the `samples` trajectories sampled per
instruction, does the one with the best R_intr (the one SIL keeps) succeed more often than the
greedy trajectory the policy already walks? There the instruction is the same for every candidate,
so only the path decides the ranking. `sr_pick_by_speaker_weight` is the SR of the trajectory kept
when the critic's log-likelihood is mixed with the policy's own, lambda log p_critic + (1 - lambda)
log pi (`sil.speaker_weight`; 1 = the critic alone, 0 = the most probable sample). It reads the
goals, so it is a diagnostic only. `auc_listener` asks the critic the rational listener's question
(Speaker-Follower's pragmatic inference): the greedy walk's posterior p(X | tau) / sum_tau' p(X | tau')
over the candidate paths the navigator itself offers (the greedy walk and the samples, each distinct
path once, a uniform prior), ranked across episodes against the greedy walk's success. It needs no goal
and no other model, and it removes how predictable the instruction is; a diagnostic beside R_intr, not
the reward.
"""

from __future__ import annotations

import numpy as np
import torch
from rcm_core.conventions import EVAL_CHUNK, NUM_VIEWS, SUCCESS_DISTANCE
from rcm_core.critic import MatchingCritic, length_normalised, require_kind
from rcm_core.metrics import evaluate, parse_results
from rcm_core.model import Navigator
from rcm_core.panorama_keys import PanoramaKeyCache

from .context import Context
from .critic_stage import critic_scores, teacher_trajectories, token_batch
from .sil import instruction_lengths, picks, sampled_and_scored
from .word_classes import TURN_WORDS

ALTERNATIVES = 4  # other trajectories of the same house each instruction is also scored under
MIN_WORD_COUNT = 20  # tokens a word needs in the split before grounding_gain ranks it
SPEAKER_WEIGHTS = (1.0, 0.95, 0.9, 0.75, 0.5, 0.0)  # the lambdas sil_selection compares
DIRECTIONS = frozenset(TURN_WORDS)
GENERIC = frozenset({"room", "area"})  # last words of room names that name no particular room


def word_groups() -> dict[str, frozenset[str]]:
    """Words grounding_gain averages by group: room names and object names (the last word of each of
    the lexicon's names, so "bedside table" counts as "table"), and the turn directions."""
    from rcm_world.lexicon import CATEGORIES, REGIONS
    rooms = {name.split()[-1] for names in REGIONS.values() for name in names} - GENERIC
    objects = {name.split()[-1] for c in CATEGORIES for name in c.synonyms} - GENERIC
    return {"rooms": frozenset(rooms), "objects": frozenset(objects - rooms), "directions": DIRECTIONS}


def roc_auc(scores: np.ndarray, positive: np.ndarray) -> float:
    """P(score of a positive > score of a negative), ties counted half; NaN without both classes."""
    scores, positive = np.asarray(scores, float), np.asarray(positive, bool)
    pos, neg = scores[positive], scores[~positive]
    if len(pos) == 0 or len(neg) == 0:
        return float("nan")
    order = np.argsort(np.concatenate([pos, neg]), kind="mergesort")
    ranks = np.empty(len(order))
    ranks[order] = np.arange(1, len(order) + 1)
    allv = np.concatenate([pos, neg])
    for v in np.unique(allv):  # average ranks over ties
        tie = allv == v
        ranks[tie] = ranks[tie].mean()
    return float((ranks[: len(pos)].sum() - len(pos) * (len(pos) + 1) / 2) / (len(pos) * len(neg)))


def roc_points(scores: np.ndarray, positive: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(false positive rate, true positive rate) at every threshold, from (0, 0) to (1, 1)."""
    scores, positive = np.asarray(scores, float), np.asarray(positive, bool)
    order = np.argsort(-scores, kind="mergesort")
    tp = np.concatenate([[0], np.cumsum(positive[order])])
    fp = np.concatenate([[0], np.cumsum(~positive[order])])
    return fp / max(1, (~positive).sum()), tp / max(1, positive.sum())


@torch.no_grad()
def critic_separation(ctx: Context, navigator: Navigator, critic: MatchingCritic, split: str,
                      prior: MatchingCritic | None = None) -> dict:
    """R_intr of `navigator`'s greedy trajectories on `split`, by outcome, and its ROC AUC (with the
    per-episode scores, outcomes and R2R results, in the split's order); with the instruction prior
    `prior`, also the AUC of the calibrated score (`auc_calibrated`, and the scores)."""
    if prior is not None:
        require_kind(prior, True, "the instruction prior")
    episodes = ctx.dataset.splits[split]
    agent = ctx.agent(navigator)
    was = navigator.training
    navigator.eval()
    cache = PanoramaKeyCache(navigator)
    scores, contrast, success, results, reference, calibrated = [], [], [], [], [], []
    for i in range(0, len(episodes), EVAL_CHUNK):
        chunk = episodes[i:i + EVAL_CHUNK]
        ro = agent.rollout(ctx.env, chunk, "greedy", record_critic=True, key_cache=cache)
        walked = agent.rollout(ctx.env, chunk, "teacher", record_critic=True)  # the reference paths
        r_intr, against_others, reference_gap, against_prior = _scores(ctx, critic, ro.critic_inputs(),
                                                                       walked.critic_inputs(), chunk, prior)
        scores.append(r_intr)
        contrast.append(against_others)
        reference.append(reference_gap)
        if prior is not None:
            calibrated.append(against_prior)
        success.append(ro.final_distance <= SUCCESS_DISTANCE)
        results += ro.results
    navigator.train(was)
    r = torch.cat(scores).numpy()
    ok = np.concatenate(success)
    gap = np.concatenate(reference)[~ok]  # on the failures
    extra = {}
    if prior is not None:
        c = np.concatenate(calibrated)
        extra = {"auc_calibrated": roc_auc(c, ok), "calibrated_scores": c.tolist()}
    return {"split": split, "auc": roc_auc(r, ok), "auc_contrast": roc_auc(np.concatenate(contrast), ok), **extra,
            "reference_wins": float((gap > 0).mean()) if len(gap) else float("nan"),
            "reference_gap": float(np.abs(gap).mean()) if len(gap) else float("nan"),
            "episodes": len(r), "successes": int(ok.sum()),
            "mean_r_success": float(r[ok].mean()) if ok.any() else float("nan"),
            "mean_r_failure": float(r[~ok].mean()) if (~ok).any() else float("nan"),
            "scores": r.tolist(), "success": ok.tolist(), "results": results}


def _scores(ctx: Context, critic: MatchingCritic, inputs: tuple[torch.Tensor, ...],
            reference: tuple[torch.Tensor, ...], chunk: list, prior: MatchingCritic | None = None
            ) -> tuple[torch.Tensor, np.ndarray, np.ndarray, np.ndarray | None]:
    """Per episode, from one pass over its own trajectory (`inputs`): R_intr; the mean log p(w | tau)
    minus its mean over up to ALTERNATIVES other trajectories of the chunk in the same house, of other
    paths (0 where there is none); the mean log p(w | tau) under the reference path (`reference`)
    minus that under the trajectory walked; and with the instruction `prior`, the mean log p(w | tau)
    minus the mean log p(w) (else None)."""
    panoramas, actions, steps = inputs
    tokens, lengths = token_batch(ctx, [e.instruction for e in chunk])
    was = critic.training
    critic.eval()
    with ctx.autocast():
        own = critic.instruction_log_prob(panoramas, actions, steps, tokens, lengths).float()
        ref = critic.instruction_log_prob(*reference, tokens, lengths).float()
        others = [[j for j, f in enumerate(chunk) if f.scan == e.scan and f.path_id != e.path_id] for e in chunk]
        alt = torch.zeros_like(own)
        for k in range(ALTERNATIVES):
            pick = torch.tensor([o[(i + k * 7) % len(o)] if o else i for i, o in enumerate(others)])
            alt += critic.instruction_log_prob(panoramas[pick], actions[pick], steps[pick], tokens, lengths).float()
        blind = None
        if prior is not None:  # the prior reads no path: one zero step stands for any
            b, d = len(chunk), prior.cfg.input_dim
            blind = prior.instruction_log_prob(torch.zeros(b, 1, NUM_VIEWS, d, device=own.device),
                                               torch.zeros(b, 1, d, device=own.device),
                                               torch.ones(b, dtype=torch.long), tokens, lengths).float()
    critic.train(was)
    per_word = lengths.to(own.device).clamp(min=1)
    contrast = (own - alt / ALTERNATIVES) / per_word
    calibrated = None if blind is None else ((own - blind) / per_word).cpu().numpy()
    return (length_normalised(own, lengths).cpu(), contrast.cpu().numpy(), ((ref - own) / per_word).cpu().numpy(),
            calibrated)


def listener_log_posterior(own: float, own_path: tuple, alternatives: list[tuple[float, tuple]]) -> float:
    """log P(tau | X) of a walk (`own` = its log p(X | tau), `own_path` its viewpoints) for a rational
    listener choosing among it and `alternatives` ((log p(X | tau'), path) pairs) with a uniform prior:
    each distinct path counts once, so repeated samples of one path do not dilute the others."""
    candidates = {own_path: float(own)}
    for score, path in alternatives:
        candidates.setdefault(path, float(score))
    return float(own) - float(np.logaddexp.reduce(np.fromiter(candidates.values(), float)))


def _paths(results: list[dict]) -> list[tuple]:
    """Each R2R result's walk as its sequence of viewpoints (the key that makes two walks the same path)."""
    return [tuple(step[0] for step in r["trajectory"]) for r in results]


def _first_after(episodes: list, i: int, offset: int, accept) -> int:
    """Index of the first episode j = i + offset, i + offset + 1, ... (cyclically) that `accept`s; i
    itself when none does."""
    n = len(episodes)
    for k in range(n):
        j = (i + offset + k) % n
        if accept(episodes[j]):
            return j
    return i


def other_house_partner(episodes: list, i: int) -> int:
    """Index of the first episode after i (cyclically, starting half the split away) in another house;
    i itself when the split has one house."""
    return _first_after(episodes, i, len(episodes) // 2, lambda e: e.scan != episodes[i].scan)


def same_house_partner(episodes: list, i: int) -> int:
    """Index of the first episode after i (cyclically) in the same house on another path; i itself
    when the house has no other path in the split."""
    me = episodes[i]
    return _first_after(episodes, i, 1, lambda e: e.scan == me.scan and e.path_id != me.path_id)


PARTNERS = {"other_house": other_house_partner, "same_house": same_house_partner}


@torch.no_grad()
def grounding_gain(ctx: Context, critic: MatchingCritic, split: str, top: int = 8,
                   groups: dict[str, frozenset[str]] | None = None, partner: str = "other_house") -> dict:
    """Mean gain per token of log p(w | w_<i, own reference path) over log p(w | w_<i, the partner's
    reference path: another house's, or another path of the same house with `partner="same_house"`),
    the mean over the tokens of each of `groups` (word_groups() by default), and the words (seen >=
    MIN_WORD_COUNT times) with the largest and smallest mean gain."""
    if partner not in PARTNERS:
        raise ValueError(f"grounding partner {partner!r} is not one of {sorted(PARTNERS)}")
    groups = word_groups() if groups is None else groups
    episodes = ctx.dataset.splits[split]
    pick = PARTNERS[partner]
    partner_eps = [episodes[pick(episodes, i)] for i in range(len(episodes))]
    was = critic.training
    critic.eval()
    sums: dict[int, float] = {}
    counts: dict[int, int] = {}
    for i in range(0, len(episodes), EVAL_CHUNK):
        chunk = episodes[i:i + EVAL_CHUNK]
        tokens, lengths = token_batch(ctx, [e.instruction for e in chunk])
        with ctx.autocast():
            own = critic.token_log_probs(*teacher_trajectories(ctx.env, chunk, ctx.device), tokens, lengths).float()
            other = critic.token_log_probs(*teacher_trajectories(ctx.env, partner_eps[i:i + EVAL_CHUNK], ctx.device),
                                           tokens, lengths).float()
        gain = (own - other).cpu().numpy()
        ids = tokens.cpu().numpy()
        for b, n in enumerate(lengths.tolist()):
            for w, g in zip(ids[b, :n].tolist(), gain[b, :n].tolist()):
                sums[w] = sums.get(w, 0.0) + g
                counts[w] = counts.get(w, 0) + 1
    critic.train(was)
    total = sum(counts.values())
    ranked = sorted(((sums[w] / counts[w], ctx.vocab.words[w]) for w in counts if counts[w] >= MIN_WORD_COUNT),
                    reverse=True)
    by_group = {}
    for name, members in groups.items():
        ids = [w for w in counts if ctx.vocab.words[w] in members]
        n = sum(counts[w] for w in ids)
        by_group[name] = {"tokens": n, "mean_gain": sum(sums[w] for w in ids) / n if n else float("nan")}
    return {"split": split, "partner": partner, "tokens": total, "mean_gain": sum(sums.values()) / max(total, 1),
            "groups": by_group,
            "largest": [[w, round(g, 4)] for g, w in ranked[:top]],
            "smallest": [[w, round(g, 4)] for g, w in ranked[-top:][::-1]]}


@torch.no_grad()
def sil_selection(ctx: Context, navigator: Navigator, critic: MatchingCritic, split: str, samples: int = 10,
                  seed: int = 0, speaker_weights: tuple[float, ...] = SPEAKER_WEIGHTS,
                  temperature: float = 1.0) -> dict:
    """SR on `split` of the greedy trajectory, of one sampled trajectory, of the sample with the best
    R_intr (SIL's pick), of the sample kept at each lambda in `speaker_weights`, and of the best sample
    (an oracle: any of them succeeds); and the mean over instructions with both outcomes among their
    samples of the within-instruction ROC AUC of R_intr; `auc_listener` (module docstring) and the mean
    number of distinct paths it chooses among. Samples are drawn at `temperature`. `by_house`
    gives greedy SR, the pick's, one sample's and the oracle's per house: whether a pick helps differs
    from house to house more than between splits (`docs/experiments.md`, "Why SIL (unseen) gains more
    on test than on val_unseen")."""
    episodes = ctx.dataset.splits[split]
    was = navigator.training
    navigator.eval()  # as SIL explores: sampling from the policy itself, without dropout
    gen = torch.Generator().manual_seed(seed)
    per_batch = max(1, EVAL_CHUNK // samples) * samples
    ok, score, posterior, listener_ok, candidates, greedy_results = [], [], [], [], [], []
    kept: dict[float, list[np.ndarray]] = {w: [] for w in speaker_weights}
    agent = ctx.agent(navigator)
    cache = PanoramaKeyCache(navigator)  # the samples' and the greedy walks' states, over all chunks
    for chunk, ro, scores in sampled_and_scored(ctx, agent, critic, episodes, samples, gen, per_batch, temperature,
                                                cache):
        success = ro.final_distance <= SUCCESS_DISTANCE
        ok.append(success)
        score.append(scores.astype(float))
        words = instruction_lengths(ctx, chunk)
        for w in speaker_weights:
            kept[w].append(success.reshape(-1, samples)[np.arange(len(chunk) // samples),
                                                        picks(words, ro, scores, samples, w)])
        # the greedy walk of each instruction, scored by the critic among its samples (log p(X | tau) = |X| log R)
        distinct = chunk[::samples]
        walked = agent.rollout(ctx.env, distinct, "greedy", record_critic=True, key_cache=cache)
        greedy_results += walked.results  # the greedy walks, scored officially below (one walk each)
        own = critic_scores(ctx, critic, walked.critic_inputs(), [e.instruction for e in distinct]).cpu().numpy()
        count = np.maximum(words, 1).astype(float)  # |X| per trajectory
        logp = count * np.log(np.maximum(scores.astype(float), 1e-300))
        own_logp = count[::samples] * np.log(np.maximum(own.astype(float), 1e-300))
        paths, own_paths = _paths(ro.results), _paths(walked.results)
        listener_ok.append(walked.final_distance <= SUCCESS_DISTANCE)
        for b in range(len(distinct)):
            group = range(b * samples, (b + 1) * samples)
            posterior.append(listener_log_posterior(own_logp[b], own_paths[b], [(logp[j], paths[j]) for j in group]))
            candidates.append(len({own_paths[b], *(paths[j] for j in group)}))
    navigator.train(was)
    greedy, scored = evaluate(parse_results(None, greedy_results), ctx.dataset, split)
    greedy_ok = {s.instr_id: bool(s.success) for s in scored}
    ok, score = np.concatenate(ok).reshape(-1, samples), np.concatenate(score).reshape(-1, samples)
    pick = ok[np.arange(len(ok)), score.argmax(1)]
    mixed = [roc_auc(score[i], ok[i]) for i in range(len(ok)) if 0 < ok[i].sum() < samples]
    by_house: dict[str, dict] = {}
    for scan in sorted({e.scan for e in episodes}):
        idx = [i for i, e in enumerate(episodes) if e.scan == scan]
        by_house[scan] = {"episodes": len(idx),
                          "sr_greedy": float(np.mean([greedy_ok[episodes[i].instr_id] for i in idx])),
                          "sr_critic_pick": float(pick[idx].mean()), "sr_sample": float(ok[idx].mean()),
                          "sr_oracle": float(ok[idx].any(1).mean())}
    return {"split": split, "episodes": len(ok), "samples": samples, "temperature": temperature,
            "sr_greedy": float(greedy["success"]),
            "sr_sample": float(ok.mean()), "sr_critic_pick": float(pick.mean()), "sr_oracle": float(ok.any(1).mean()),
            "sr_pick_by_speaker_weight": {str(w): float(np.concatenate(v).mean()) for w, v in kept.items()},
            "instructions_with_both": len(mixed), "auc_within": float(np.mean(mixed)) if mixed else float("nan"),
            "auc_listener": roc_auc(np.array(posterior), np.concatenate(listener_ok)),
            "listener_candidates": float(np.mean(candidates)),
            "by_house": by_house}
