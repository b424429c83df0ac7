"""The supervised stage's names contrast (`supervised.names_contrast`): the same teacher-forced walk
decided again with the instruction's names swapped, and the loss term built on the two. ROS-free."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from conftest import small_config


@pytest.mark.parametrize("feedback", [False, True])
def test_the_contrast_pass_differs_from_the_own_pass_only_by_the_words(feedback: bool, tiny_world: Path,
                                                                       tmp_path: Path) -> None:
    """Under dropout, the same words give the same log-probabilities in both passes: the shared walk
    (or, with model.text_feedback, the whole walk decided twice) draws the same masks."""
    from rcm_trainer.context import Context
    from rcm_trainer.word_classes import NAME, swap_names

    ctx = Context.create(small_config(tiny_world, tmp_path, f"model.text_feedback={str(feedback).lower()}"))
    model = ctx.new_navigator().train()  # dropout on: the two passes must draw the same masks
    agent = ctx.agent(model)
    batch = ctx.dataset.splits["train"][:8]
    assert all(NAME.search(e.instruction) for e in batch), "the tiny world's instructions name rooms and objects"
    # the same words: the encoder's masks differ (drawn apart), so compare with the encoder's dropout off
    model.encoder.drop.p = 0.0
    torch.manual_seed(0)
    same = agent.rollout(ctx.env, batch, "teacher", contrast=[e.instruction for e in batch])
    own = torch.stack(same.log_prob, 1)
    assert torch.equal(own, same.contrast_log_prob)
    rng = np.random.default_rng(0)
    swapped = [swap_names(e.instruction, rng) for e in batch]
    assert all(s != e.instruction for s, e in zip(swapped, batch))
    torch.manual_seed(0)
    other = agent.rollout(ctx.env, batch, "teacher", contrast=swapped)
    assert not torch.allclose(torch.stack(other.log_prob, 1), other.contrast_log_prob)
    with pytest.raises(ValueError, match="contrast needs teacher forcing"):
        agent.rollout(ctx.env, batch, "greedy", contrast=swapped)
    with pytest.raises(ValueError, match="one instruction per episode"):
        agent.rollout(ctx.env, batch, "teacher", contrast=swapped[:3])


@pytest.mark.parametrize("feedback", [False, True])
def test_the_contrast_pass_is_a_teacher_walk_under_the_other_words(feedback: bool, tiny_world: Path,
                                                                   tmp_path: Path) -> None:
    """Without dropout the contrast pass, which shares the own pass's trajectory recurrence, gives the
    log-probabilities and gradients of a teacher-forced walk of its own under the swapped words."""
    from rcm_trainer.context import Context
    from rcm_trainer.word_classes import swap_names

    # fp32: the check is of the algebra. In bf16 (precision auto on AMX / AVX512-BF16) the forward
    # passes still agree exactly, but the shared recurrence's gradient is the small difference of the
    # two terms' gradients, each rounded to 8 bits apart or summed first: 30-94 % apart on this model.
    ctx = Context.create(small_config(tiny_world, tmp_path, f"model.text_feedback={str(feedback).lower()}",
                                      "common.precision=fp32"))
    model = ctx.new_navigator().eval()
    agent = ctx.agent(model)
    batch = ctx.dataset.splits["train"][:8]
    rng = np.random.default_rng(1)
    swapped = [swap_names(e.instruction, rng) for e in batch]
    both = agent.rollout(ctx.env, batch, "teacher", contrast=swapped)
    alone = [agent.rollout(ctx.env, batch, "teacher"), agent.rollout(ctx.env, [replace(e, instruction=x) for e, x in
                                                                           zip(batch, swapped)], "teacher")]
    assert torch.allclose(torch.stack(both.log_prob, 1), torch.stack(alone[0].log_prob, 1), atol=1e-5)
    assert torch.allclose(both.contrast_log_prob, torch.stack(alone[1].log_prob, 1), atol=1e-5)

    def grads(value: torch.Tensor) -> list[torch.Tensor]:
        model.zero_grad()
        value.backward()
        return [p.grad.clone() for p in model.parameters() if p.grad is not None]

    active = both.active_mask().T.to(both.contrast_log_prob)
    shared = grads(((torch.stack(both.log_prob, 1) - both.contrast_log_prob) * active).sum())
    apart = grads(((torch.stack(alone[0].log_prob, 1) - torch.stack(alone[1].log_prob, 1)) * active).sum())
    assert len(shared) == len(apart) and all(torch.allclose(a, b, atol=1e-4) for a, b in zip(shared, apart))


def test_a_given_number_of_names_is_swapped_and_the_rest_kept(tiny_world: Path) -> None:
    from rcm_core.dataset import R2RDataset
    from rcm_trainer.word_classes import NAME, swap_names

    texts = [e.instruction for e in R2RDataset(tiny_world, ("train",)).splits["train"][:40]]
    for text in texts:
        names = [m.lower() for m in NAME.findall(text)]
        assert len(names) >= 2, text
        for count, changed in ((1, 1), (2, 2), (0, len(names)), (99, len(names))):
            rng = np.random.default_rng(len(text))
            out = [m.lower() for m in NAME.findall(swap_names(text, rng, count))]
            # a replacement is a name of another thing, so each swapped slot differs from its original
            assert len(out) == len(names) and sum(a != b for a, b in zip(names, out)) == changed, (text, count)
    assert swap_names(texts[0], np.random.default_rng(3)) == swap_names(texts[0], np.random.default_rng(3), 0)


def test_sl_loss_adds_the_listener_term_on_the_log_likelihood_ratio(tiny_world: Path, tmp_path: Path) -> None:
    from rcm_trainer.context import Context
    from rcm_trainer.supervised import sl_loss
    from rcm_trainer.word_classes import swap_names

    from rcm_trainer.config import load_config

    ctx = Context.create(small_config(tiny_world, tmp_path))
    model = ctx.new_navigator().eval()  # no dropout: each call decides the same
    agent = ctx.agent(model)
    batch = ctx.dataset.splits["train"][:8]
    rng = np.random.default_rng(5)
    swapped = [swap_names(e.instruction, rng) for e in batch]
    with torch.no_grad():
        ro = agent.rollout(ctx.env, batch, "teacher", contrast=swapped)
        active = ro.active_mask()
        plain = (torch.stack(ro.target_nll) * active).sum() / active.sum()
        ratio = ((torch.stack(ro.log_prob, 1) - ro.contrast_log_prob) * active.T).sum(1)
        info: dict = {}
        loss = sl_loss(agent, ctx, batch, names_contrast=2.0, swap_rng=np.random.default_rng(5), info=info)
        off = sl_loss(agent, ctx, batch)
    assert torch.allclose(off, plain, atol=1e-5)
    assert torch.allclose(loss, plain + 2.0 * F.softplus(-ratio).mean(), atol=1e-5)
    assert info["names_contrast"] == pytest.approx(float(F.softplus(-ratio).mean()), abs=1e-5)
    assert info["names_log_ratio"] == pytest.approx(float(ratio.mean()), abs=1e-4)
    with pytest.raises(ValueError, match="supervised.names_contrast"):
        load_config(sets=["supervised.names_contrast=-1"])


def test_training_with_the_contrast_makes_the_names_count(tiny_world: Path, tmp_path: Path) -> None:
    """On one batch, steps with the term raise the walk's log-likelihood ratio, own names against
    swapped ones, well above what the same steps without it reach."""
    from rcm_trainer.context import Context
    from rcm_trainer.supervised import sl_loss

    def ratio_after(weight: float) -> float:
        ctx = Context.create(small_config(tiny_world, tmp_path / str(weight), "model.dropout=0"))
        torch.manual_seed(0)
        model = ctx.new_navigator()
        agent = ctx.agent(model)
        batch = ctx.dataset.splits["train"][:16]
        opt = torch.optim.Adam(model.parameters(), lr=3e-3)
        for _ in range(25):
            loss = sl_loss(agent, ctx, batch, names_contrast=weight, swap_rng=np.random.default_rng(1))
            opt.zero_grad()
            loss.backward()
            opt.step()
        info: dict = {}
        with torch.no_grad():
            sl_loss(agent, ctx, batch, names_contrast=1.0, swap_rng=np.random.default_rng(2), info=info)
        return info["names_log_ratio"]

    without, with_term = ratio_after(0.0), ratio_after(5.0)
    assert with_term > without + 1.0, (without, with_term)
