"""The fast path computes what the original trainer computed (issue: "the same numbers").

The reference (`reference_navigator.py`) is the original step-by-step fp32 navigator; the product's
navigator runs the padded instruction LSTM, cached textual keys, the batched-over-time teacher-forced
pass, the byte-table dropout and, in bf16, autocast. Tolerances: fp32 agrees to 1e-5 on the loss;
bf16 agrees to 2 % on the loss and its gradient points the same way (cosine >= 0.99)."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import torch
from conftest import small_config
from rcm_core.model import Dropout, native_bf16, resolve_precision
from rcm_core.rollout import NavigatorAgent
from reference_navigator import ReferenceNavigator, reference_teacher_loss


def _pair(tiny_world: Path, tmp_path: Path, cross_modal: bool = True):
    from rcm_trainer.context import Context

    ctx = Context.create(small_config(tiny_world, tmp_path, "model.dropout=0.0", "common.precision=fp32"))
    torch.manual_seed(0)
    nav = ctx.new_navigator(cross_modal)
    ref = ReferenceNavigator(nav.cfg)
    ref.load_state_dict(nav.state_dict())  # the same parameters, by name
    return ctx, nav, ref, ctx.dataset.splits["train"][:16]


def _fast_loss(ctx, nav, episodes, precision: str) -> torch.Tensor:
    from rcm_trainer.supervised import sl_loss

    return sl_loss(NavigatorAgent(nav, ctx.vocab, precision=precision), ctx, episodes)


def _grads(model: torch.nn.Module) -> dict[str, torch.Tensor]:
    return {n: p.grad.detach().clone() for n, p in model.named_parameters() if p.grad is not None}


@pytest.mark.parametrize("cross_modal", [True, False])
def test_fp32_loss_gradients_and_adam_step_match_the_reference(tiny_world: Path, tmp_path: Path,
                                                               cross_modal: bool) -> None:
    ctx, nav, ref, eps = _pair(tiny_world, tmp_path, cross_modal)
    nav.train()
    ref.train()
    fast = _fast_loss(ctx, nav, eps, "fp32")
    slow = reference_teacher_loss(ref, ctx.vocab, ctx.env, eps)
    assert abs(fast.item() - slow.item()) <= 1e-5, (fast.item(), slow.item())
    fast.backward()
    slow.backward()
    g_fast, g_slow = _grads(nav), _grads(ref)
    assert g_fast.keys() == g_slow.keys()
    for name in g_fast:
        torch.testing.assert_close(g_fast[name], g_slow[name], rtol=1e-4, atol=1e-6, msg=name)
    before = {n: p.detach().clone() for n, p in nav.named_parameters()}
    for model in (nav, ref):
        opt = torch.optim.Adam(model.parameters(), lr=1e-4, weight_decay=5e-4)
        opt.step()
    step_fast = torch.cat([(p.detach() - before[n]).flatten() for n, p in nav.named_parameters()])
    step_slow = torch.cat([(p.detach() - before[n]).flatten() for n, p in ref.named_parameters()])
    # Adam's first step is lr * sign(g) where g is not ~0: the two steps agree almost everywhere
    assert torch.nn.functional.cosine_similarity(step_fast, step_slow, dim=0) > 0.999
    assert (step_fast - step_slow).abs().max() <= 2e-4 + 1e-7


# bf16 runs where the hardware has it natively; elsewhere test_precision_names checks that it is refused
needs_bf16 = pytest.mark.skipif(not native_bf16("cpu"), reason="this CPU has no AMX / AVX512-BF16")


@needs_bf16
def test_bf16_loss_and_gradient_stay_close_to_the_reference(tiny_world: Path, tmp_path: Path) -> None:
    ctx, nav, ref, eps = _pair(tiny_world, tmp_path)
    fast = _fast_loss(ctx, nav, eps, "bf16")
    slow = reference_teacher_loss(ref, ctx.vocab, ctx.env, eps)
    assert abs(fast.item() - slow.item()) <= 0.02 * abs(slow.item())
    fast.backward()
    slow.backward()
    g_fast, g_slow = _grads(nav), _grads(ref)
    flat_fast = torch.cat([g_fast[n].flatten() for n in sorted(g_fast)])
    flat_slow = torch.cat([g_slow[n].flatten() for n in sorted(g_slow)])
    assert torch.nn.functional.cosine_similarity(flat_fast, flat_slow, dim=0) > 0.99


def test_sampling_path_decides_like_the_reference(tiny_world: Path, tmp_path: Path) -> None:
    """Greedy rollouts (one `step` per decision, the node's and RL's path) take the reference's actions."""
    ctx, nav, ref, _ = _pair(tiny_world, tmp_path)
    nav.eval()
    ref.eval()
    eps = ctx.dataset.splits["val_unseen"][:24]
    with torch.no_grad():
        ro = NavigatorAgent(nav, ctx.vocab, precision="fp32").rollout(ctx.env, eps, "greedy")
        tokens, lengths = ctx.vocab.batch([e.instruction for e in eps])
        words, mask = ref.encode(torch.from_numpy(tokens), torch.from_numpy(lengths))
        obs = ctx.env.reset(eps)
        state = ref.init_state(len(eps), torch.device("cpu"))
        prev = torch.zeros(len(eps), ref.cfg.input_dim)
        import numpy as np

        for t in range(len(ro.actions)):
            pano = torch.from_numpy(np.concatenate([obs.panorama, obs.view_orient], axis=2))
            cand = torch.from_numpy(obs.cand_feat)
            logits, state = ref.step(words, mask, pano, cand, torch.from_numpy(obs.cand_mask), prev, state)
            action = logits.argmax(1)
            active = ro.active[t]
            assert (action.numpy()[active] == ro.actions[t][active]).all(), t
            prev = cand[torch.arange(len(eps)), action]
            obs = ctx.env.step(np.where(active, action.numpy(), 0))


def test_critic_trajectory_encoding_matches_the_reference(tiny_world: Path, tmp_path: Path) -> None:
    from rcm_trainer.critic_stage import teacher_trajectories
    from reference_navigator import TrajectoryCell as ReferenceCell

    ctx, _, _, eps = _pair(tiny_world, tmp_path)
    critic = ctx.new_critic().eval()
    cfg = critic.cfg
    ref = ReferenceCell(cfg.input_dim, cfg.trajectory_hidden, cfg.history_attention_dim, 0.0).eval()
    ref.load_state_dict(critic.trajectory.state_dict())
    panos, acts, steps = teacher_trajectories(ctx.env, eps, torch.device("cpu"))
    with torch.no_grad():
        (hs, mask, _, _), (h, c) = critic.encode(panos, acts, steps)
        state = ref.init_state(len(eps), torch.device("cpu"))
        outs = []
        for i in range(panos.shape[1]):  # the original loop: state frozen after a trajectory's end
            _, new = ref(panos[:, i], acts[:, i], state)
            keep = mask[:, i, None]
            state = (torch.where(keep, new[0], state[0]), torch.where(keep, new[1], state[1]))
            outs.append(new[0])
    torch.testing.assert_close(hs, torch.stack(outs, 1), rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(h, state[0], rtol=1e-5, atol=1e-6)


def test_dropout_keeps_half_scales_by_two_and_passes_the_mask_back() -> None:
    torch.manual_seed(0)
    drop = Dropout(0.5).train()
    x = torch.ones(1000, 1003, requires_grad=True)  # not a multiple of 64 elements
    y = drop(x)
    keep = y.detach() != 0
    assert set(torch.unique(y.detach()).tolist()) == {0.0, 2.0}
    assert abs(keep.float().mean().item() - 0.5) < 0.003  # 1M draws: std 0.0005
    # neighbouring elements are independent (each bit of a draw is one element)
    pair = (keep[:, 1:] & keep[:, :-1]).float().mean().item()
    assert abs(pair - 0.25) < 0.003
    y.sum().backward()
    assert torch.equal(x.grad, keep.float() * 2)
    assert torch.equal(drop.eval()(x), x)
    assert torch.equal(Dropout(0.0).train()(x), x)


@pytest.mark.parametrize("p", [0.2, 0.1, 0.35])
def test_dropout_at_other_p_keeps_one_minus_p_and_scales_back(p: float) -> None:
    from rcm_core.model import DROP_LEVELS

    torch.manual_seed(1)
    drop = Dropout(p).train()
    x = torch.ones(1000, 1001, requires_grad=True)
    y = drop(x)
    keep = y.detach() != 0
    p_eff = round(p * DROP_LEVELS) / DROP_LEVELS
    assert abs(p_eff - p) <= 0.5 / DROP_LEVELS
    values = torch.unique(y.detach()).tolist()
    assert len(values) == 2 and values[0] == 0.0 and values[1] == pytest.approx(1 / (1 - p_eff), rel=1e-6)
    assert abs(keep.float().mean().item() - (1 - p)) < 0.003  # 1M draws: std <= 0.0005
    pair = (keep[:, 1:] & keep[:, :-1]).float().mean().item()  # neighbours come from one draw: independent?
    assert abs(pair - (1 - p) ** 2) < 0.003
    assert abs(y.detach().mean().item() - 1.0) < 0.004  # inverted dropout keeps the expectation
    y.sum().backward()
    assert torch.equal(x.grad, y.detach())  # d(x * m)/dx = m
    bf = drop(torch.ones(64, 36, 100, dtype=torch.bfloat16))
    assert bf.dtype == torch.bfloat16 and abs((bf != 0).float().mean().item() - (1 - p)) < 0.01
    with pytest.raises(ValueError, match="dropout p"):
        Dropout(1.0)


def test_orientation_dropout_switch_spares_the_orientation_features_only(tiny_world: Path, tmp_path: Path) -> None:
    """`model.drop_orientation=false`: in training, dropout zeroes image-feature entries of views and
    candidates but never their 128 orientation entries; by default both are dropped; in eval, nothing."""
    from rcm_trainer.context import Context

    for switch, orientation_dropped in (("model.drop_orientation=false", False), ("model.drop_orientation=true", True)):
        ctx = Context.create(small_config(tiny_world, tmp_path, "common.precision=fp32", "model.dropout=0.5", switch))
        nav = ctx.new_navigator().train()
        d = nav.cfg.feature_dim
        x = torch.ones(8, 36, nav.cfg.input_dim)
        torch.manual_seed(0)
        y = nav.drop_views(x)
        assert y.shape == x.shape
        image, orientation = y[..., :d], y[..., d:]
        assert 0.4 < (image == 0).float().mean().item() < 0.6
        assert ((orientation == 0).float().mean().item() > 0.4) == orientation_dropped
        if not orientation_dropped:
            assert torch.equal(orientation, x[..., d:])
        assert torch.equal(nav.eval().drop_views(x), x)


def test_precision_names() -> None:
    assert resolve_precision("fp32", "cpu") == "fp32"
    if native_bf16("cpu"):
        assert resolve_precision("bf16", "cpu") == "bf16"
        assert resolve_precision("auto", "cpu") == "bf16"
    else:  # oneDNN has no bf16 LSTM here: refused up front, not a failure mid-run
        with pytest.raises(ValueError, match="precision bf16: device cpu has no native bf16"):
            resolve_precision("bf16", "cpu")
        assert resolve_precision("auto", "cpu") == "fp32"
    with pytest.raises(ValueError, match="precision"):
        resolve_precision("fp8", "cpu")


@needs_bf16
def test_short_supervised_run_reaches_the_same_validation_metrics_in_bf16(tiny_world: Path, tmp_path: Path) -> None:
    """The same seed trained in fp32 and in bf16: validation SR and SPL within 10 points (the tiny world's
    val_unseen has 30 episodes, so one episode is 3.3 points; a run's seed spread is larger)."""
    from rcm_trainer.context import Context
    from rcm_trainer.supervised import train_supervised

    scores = {}
    for precision in ("fp32", "bf16"):
        ctx = Context.create(small_config(tiny_world, tmp_path / precision, "supervised.iterations=40",
                                          "supervised.lr=1e-3", "supervised.patience=100",
                                          f"common.precision={precision}"))
        nav = ctx.new_navigator()
        result = train_supervised(ctx, nav, "sl")
        summary, _ = ctx.evaluate_navigator(nav, "val_unseen")
        scores[precision] = (100 * summary["success"], 100 * summary["spl"], result.history[-1]["loss"])
    (sr32, spl32, loss32), (sr16, spl16, loss16) = scores["fp32"], scores["bf16"]
    assert abs(sr32 - sr16) <= 10 and abs(spl32 - spl16) <= 10, scores
    assert math.isfinite(loss16) and abs(loss32 - loss16) <= 0.25 * loss32, scores


@pytest.mark.parametrize(("switch", "cross_modal"), [("model.text_feedback=true", True),
                                                     ("model.text_feedback=true", False),
                                                     ("model.action_hidden=16", True)])
def test_model_switches_decide_the_same_batched_step_by_step_and_in_beam_search(tiny_world: Path, tmp_path: Path,
                                                                                switch: str, cross_modal: bool) -> None:
    """With `model.text_feedback` the textual context runs inside the recurrence (and the state carries
    it); with `model.action_hidden` the action query has a hidden layer. Either way the teacher-forced
    pass, one `step` per decision, a compacting greedy rollout and beam search agree."""
    import numpy as np
    from rcm_core.beam_search import beam_search
    from rcm_trainer.context import Context

    ctx = Context.create(small_config(tiny_world, tmp_path, "model.dropout=0.0", "common.precision=fp32", switch))
    torch.manual_seed(0)
    nav = ctx.new_navigator(cross_modal).eval()
    feedback = switch.startswith("model.text_feedback")
    reads = nav.cfg.language_hidden if feedback else 0
    assert nav.trajectory.lstm.input_size == 2 * nav.cfg.input_dim + reads
    assert (nav.w_m is not None) == (not feedback)
    agent = NavigatorAgent(nav, ctx.vocab, precision="fp32")
    eps = ctx.dataset.splits["train"][:12]
    with torch.no_grad():
        teacher = agent.rollout(ctx.env, eps, "teacher")
        words = agent.encode([e.instruction for e in eps])
        obs = ctx.env.reset(eps)
        state = nav.init_state(len(eps), torch.device("cpu"))
        assert len(state) == (3 if feedback else 2)
        prev = torch.zeros(len(eps), nav.cfg.input_dim)
        from rcm_core.rollout import observation_tensors

        for t in range(len(teacher.actions)):
            pano, cand, mask = observation_tensors(obs, torch.device("cpu"))
            logits, state = nav.step(words, pano, cand, mask, prev, state)
            act = torch.from_numpy(np.maximum(obs.teacher, 0))
            nll = -torch.log_softmax(logits, 1).gather(1, act[:, None]).squeeze(1)
            on = teacher.active[t]
            torch.testing.assert_close(nll[on], teacher.target_nll[t][on], rtol=1e-4, atol=1e-5)
            prev = cand[torch.arange(len(eps)), act]
            obs = ctx.env.step(np.where(on, act.numpy(), 0))
        val = ctx.dataset.splits["val_unseen"][:24]
        greedy = agent.rollout(ctx.env, val, "greedy")  # compacts its batch
        replay = agent.rollout(ctx.env, val, "replay", replay=greedy.action_sequences())
        for t in range(len(greedy.actions)):
            on = greedy.active[t]
            torch.testing.assert_close(greedy.log_prob[t][on], replay.log_prob[t][on], rtol=1e-4, atol=1e-5)
        ep = ctx.dataset.splits["val_unseen"][0]
        result = beam_search(nav, ctx.env, ep, agent.encode([ep.instruction]), 3, torch.device("cpu"))
    assert result.finished


@pytest.mark.parametrize("mode", ["teacher", "greedy"])
def test_environment_masks_reach_every_view_candidate_and_previous_action_of_their_episode(
        tiny_world: Path, tmp_path: Path, mode: str) -> None:
    """`feature_masks` row b multiplies the image channels of everything episode b's navigator reads
    (panorama, candidates, the previous action); orientation and the critic's records stay unmasked."""
    import numpy as np
    from rcm_core.env_dropout import channel_masks

    ctx, nav, _, eps = _pair(tiny_world, tmp_path)
    nav.eval()
    d = nav.cfg.feature_dim
    masks = channel_masks(len(eps), d, 0.5, np.random.default_rng(0))
    seen: list[tuple[torch.Tensor, ...]] = []
    original = nav.decide_sequence

    def spy(instruction, panoramas, candidates, cand_mask, prev_actions, *rest, **kw):
        seen.append((panoramas, candidates, cand_mask, prev_actions))
        return original(instruction, panoramas, candidates, cand_mask, prev_actions, *rest, **kw)

    nav.decide_sequence = spy
    agent = NavigatorAgent(nav, ctx.vocab, precision="fp32")
    with torch.no_grad():
        plain = agent.rollout(ctx.env, eps, mode, record_critic=True)
        n_plain = len(seen)
        masked = agent.rollout(ctx.env, eps, mode, record_critic=True, feature_masks=masks)
    raw, dropped = seen[:n_plain], seen[n_plain:]
    if mode == "teacher":  # the same walk both times: compare input for input
        for a, b in zip(raw, dropped):
            for x, y in ((a[0], b[0]), (a[1], b[1]), (a[3], b[3])):
                shape = (len(eps),) + (1,) * (x.dim() - 2) + (d,)
                torch.testing.assert_close(y[..., :d], x[..., :d] * masks.view(shape))
                assert torch.equal(y[..., d:], x[..., d:])
        assert any((b[0][..., :d] == 0).any() for b in dropped)
    else:  # greedy: the first decision sees the same panoramas, masked; the critic records them unmasked
        shape = (len(eps), 1, 1, d)
        torch.testing.assert_close(dropped[0][0][..., :d], raw[0][0][..., :d] * masks.view(shape))
        torch.testing.assert_close(masked.critic_panoramas[0], plain.critic_panoramas[0])
    assert plain.action_sequences() != masked.action_sequences() or mode == "teacher"
