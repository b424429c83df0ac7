"""Stage 3: supervised warm start, L_sl = -E[log pi(a*_t | s_t)] (lr 5e-4: the paper has 1e-4; config.py says why).

a*_t is the teacher action (the next step of the shortest path from where the agent is; STOP at the
goal). With `feedback = teacher` the agent follows a*_t (teacher forcing); with `sample` it follows
actions sampled from its own policy and learns a*_t at the states it reaches (student forcing); with
`mixed` each batch is walked both ways and L = L_teacher + student_weight * L_sample, so the agent
also learns to recover from states off the reference path.

`anneal_iterations` > 0 adds a second phase, logged as stage `<stage>_anneal`: from the first phase's
best checkpoint, the same loss at lr * `anneal_factor`, early-stopped the same way; the first phase's
best competes as its iteration 0, so the anneal can only keep or improve the selection score.
With `anneal_on_original` the second phase trains on the original train split only, without the
speaker's augmentation: Speaker-Follower's schedule (train on augmented and original data, then
fine-tune on the original; with `anneal_factor` 1 at the same lr).

`env_dropout` > 0 (a measured deviation, R2R-EnvDrop's environmental dropout): each training episode
sees its views and candidates with one set of image channels dropped along its whole path.

`turn_dropout` p > 0 (a deviation, off by default): each training episode, with probability p, comes
without its turn words ("left", "right", "straight", "around"; `word_classes.without_turns`), so that
only the names of rooms and objects tell those episodes' decisions apart. The language-use check shows
that the navigators follow the turns and not the names (swapping every name costs them at most 2.5
points on val_unseen). `turn_dropout_end` >= 0 makes it a schedule: p moves linearly from
`turn_dropout` at the first iteration to `turn_dropout_end` at the stage's last (the anneal keeps the
end value), so that a navigator first made to read the names can learn the turns beside them.

`open_step_weight` w > 0 (a deviation, off by default): under teacher forcing, the decisions that the
turn words leave open (`turn_choices`: another path of the split's shape from the same start, with the
same turn words, parts from the reference there) weigh 1 + w in the loss, the others 1, and the loss
is the weighted mean. Those are the decisions only the names can settle.

`names_contrast` lambda > 0 (a deviation, off by default): under teacher forcing the same walk is also
decided with every room and object name of its instruction swapped (`word_classes.swap_names`, the
language-use check's swap), and the loss adds lambda * mean_b softplus(-r_b), with
r_b = sum_t log pi(a*_t | s_t, X_b) - log pi(a*_t | s_t, X'_b) the log-likelihood ratio of the reference
walk under its instruction X_b against the names-swapped X'_b, over the episodes whose instruction has
a name. That is -log of the posterior of X_b among {X_b, X'_b} given the walk (a listener's choice
between the two): the navigator's own likelihood must tell the right names from wrong ones. Both passes
draw the same dropout masks past the instruction encoder, so the term's gradient comes only through
what the navigator reads of the names: where it ignores them, r_b = 0 and the two passes' gradients cancel.
`names_contrast_swaps` k > 0 swaps only k of the instruction's names, drawn at random: one wrong name
in a sentence is hard to tell from the words alone, so the walk's views must tell it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace

import numpy as np
import torch
import torch.nn.functional as F
from rcm_core.dataset import Episode
from rcm_core.env_dropout import channel_masks
from rcm_core.model import Navigator
from rcm_core.rollout import NavigatorAgent

from .config import SupervisedConfig
from .context import Context, FitResult, batches, fit
from .turn_choices import OpenDecisions
from .word_classes import swap_names, without_turns

FEEDBACK = ("teacher", "sample", "mixed")


def sl_loss(agent: NavigatorAgent, ctx: Context, batch: list[Episode], feedback: str = "teacher",
            generator: torch.Generator | None = None, student_weight: float = 0.5, env_dropout: float = 0.0,
            mask_rng: np.random.Generator | None = None, open_steps: OpenDecisions | None = None,
            open_step_weight: float = 0.0, names_contrast: float = 0.0,
            swap_rng: np.random.Generator | None = None, info: dict | None = None,
            names_swaps: int = 0) -> torch.Tensor:
    """The stage's loss on one batch. With `open_steps` and `open_step_weight` > 0, the teacher-forced
    decisions it reports open weigh 1 + open_step_weight (the weighted mean over decisions). With
    `names_contrast` > 0 the teacher-forced loss adds the names contrast (the module's docstring); its
    value and the mean log-likelihood ratio r_b go into `info` when given."""
    if feedback not in FEEDBACK:
        raise ValueError(f"supervised.feedback {feedback!r} is not one of {FEEDBACK}")
    if feedback == "mixed":
        return (sl_loss(agent, ctx, batch, "teacher", env_dropout=env_dropout, mask_rng=mask_rng,
                        open_steps=open_steps, open_step_weight=open_step_weight, names_contrast=names_contrast,
                        swap_rng=swap_rng, info=info, names_swaps=names_swaps)
                + student_weight * sl_loss(agent, ctx, batch, "sample", generator, env_dropout=env_dropout,
                                           mask_rng=mask_rng))
    masks = None
    if env_dropout > 0:
        masks = channel_masks(len(batch), ctx.dataset.feature_dim, env_dropout,
                              mask_rng if mask_rng is not None else np.random.default_rng()).to(ctx.device)
    contrast = None
    if feedback == "teacher" and names_contrast > 0:
        rng = swap_rng if swap_rng is not None else np.random.default_rng()
        contrast = [swap_names(e.instruction, rng, names_swaps) for e in batch]
    ro = agent.rollout(ctx.env, batch, feedback, generator=generator, feature_masks=masks, contrast=contrast)
    active = ro.active_mask().to(ctx.device)  # [T, B]
    mask = active
    if feedback == "teacher" and open_steps is not None and open_step_weight > 0:
        opened = torch.from_numpy(open_steps.mask(batch, mask.shape[0])).to(mask)
        mask = mask * (1 + open_step_weight * opened)
    loss = (torch.stack(ro.target_nll) * mask).sum() / mask.sum()
    if contrast is None:
        return loss
    named = torch.tensor([x != e.instruction for x, e in zip(contrast, batch)], device=ctx.device)
    if not named.any():
        return loss
    ratio = ((torch.stack(ro.log_prob, 1) - ro.contrast_log_prob) * active.T).sum(1)[named]  # r_b
    term = F.softplus(-ratio).mean()
    if info is not None:
        info.update({"names_contrast": float(term.detach()), "names_log_ratio": float(ratio.detach().mean())})
    return loss + names_contrast * term


def drop_batch_turns(batch: list[Episode], p: float, rng: np.random.Generator) -> list[Episode]:
    """The batch with each episode's turn words removed with probability `p` (one draw per episode)."""
    return [replace(e, instruction=without_turns(e.instruction)) if rng.random() < p else e for e in batch]


def turn_dropout_at(cfg: SupervisedConfig, iteration: int) -> float:
    """The turn-dropout probability at `iteration` of the main phase: `turn_dropout` throughout, or,
    with `turn_dropout_end` >= 0, linear from `turn_dropout` at 0 to `turn_dropout_end` at the last."""
    if cfg.turn_dropout_end < 0:
        return cfg.turn_dropout
    frac = min(iteration / max(cfg.iterations - 1, 1), 1.0)
    return cfg.turn_dropout + (cfg.turn_dropout_end - cfg.turn_dropout) * frac


def selection_score(ctx: Context, model: Navigator) -> dict:
    """SPL and SR on the selection split (`spl` decides), and on each curve split as `<split>_spl`,
    `<split>_success` (logged for the learning curves, never used to select)."""
    c = ctx.cfg.common
    summary, _ = ctx.evaluate_navigator(model, c.select_split)
    score = {"spl": summary["spl"], "success": summary["success"]}
    for split in [s.strip() for s in c.curve_splits.split(",") if s.strip() and s.strip() != c.select_split]:
        other, _ = ctx.evaluate_navigator(model, split)
        score.update({f"{split}_spl": other["spl"], f"{split}_success": other["success"]})
    return score


def train_supervised(ctx: Context, model: Navigator, stage: str, extra: list[Episode] | None = None) -> FitResult:
    cfg = ctx.cfg.supervised
    agent = ctx.agent(model)
    data = ctx.dataset.splits["train"] + list(extra or [])
    it = batches(data, ctx.cfg.common.batch_size, ctx.rng(stage))
    # a stream of its own, so that the switch off leaves the batches as they were
    turns_rng = ctx.rng(stage + "/turn_dropout") if cfg.turn_dropout > 0 or cfg.turn_dropout_end > 0 else None
    gen = torch.Generator().manual_seed(ctx.cfg.common.seed)
    mask_rng = ctx.rng(stage + "/env_dropout")
    open_steps = OpenDecisions(ctx.dataset) if cfg.open_step_weight > 0 else None
    swap_rng = ctx.rng(stage + "/names_contrast") if cfg.names_contrast > 0 else None

    def phase(name: str, lr: float, iterations: int, it, turn_p: Callable[[int], float]) -> FitResult:
        def batch(i: int) -> list[Episode]:
            b = next(it)
            return drop_batch_turns(b, turn_p(i), turns_rng) if turns_rng is not None else b

        def step(i: int) -> tuple[torch.Tensor, dict]:
            info: dict = {}
            loss = sl_loss(agent, ctx, batch(i), cfg.feedback, gen, cfg.student_weight, cfg.env_dropout, mask_rng,
                           open_steps, cfg.open_step_weight, cfg.names_contrast, swap_rng, info,
                           cfg.names_contrast_swaps)
            return loss, info

        return fit(ctx, name, model, lr, iterations, cfg.patience, step,
                   lambda: selection_score(ctx, model), "spl", weight_decay=cfg.weight_decay,
                   streams={"batches": it, "feedback": gen, "env_dropout": mask_rng,
                            **({"turn_dropout": turns_rng} if turns_rng is not None else {}),
                            **({"names_contrast": swap_rng} if swap_rng is not None else {})})

    if not 0.0 < cfg.anneal_factor <= 1.0:
        raise ValueError(f"supervised.anneal_factor {cfg.anneal_factor} must be in (0, 1]")
    main = phase(stage, cfg.lr, cfg.iterations, it, lambda i: turn_dropout_at(cfg, i))
    if cfg.anneal_iterations <= 0:
        return main
    if cfg.anneal_on_original and extra:  # a stream of its own, so the switch leaves phase one as it was
        it = batches(ctx.dataset.splits["train"], ctx.cfg.common.batch_size, ctx.rng(stage + "_anneal"))
    end_p = turn_dropout_at(cfg, cfg.iterations)
    tail = phase(f"{stage}_anneal", cfg.lr * cfg.anneal_factor, cfg.anneal_iterations, it,  # from main's best
                 lambda _: end_p)
    # iterations counted on from the first phase's best checkpoint, where the anneal starts
    history = main.history + [{**h, "iteration": main.best_iteration + h["iteration"]} for h in tail.history]
    best_it = main.best_iteration + tail.best_iteration
    return FitResult(tail.best_score, best_it, main.iterations + tail.iterations, main.seconds + tail.seconds,
                     history, main.resumed_seconds + tail.resumed_seconds)
