"""Models, losses and rewards of RCM + SIL against hand-computed values; checkpoints; SIL's blindness
to goals; the trainer's stages and data-parallel training on the tiny world."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import small_config
from rcm_core.checkpoint import CheckpointError, load_model, save_checkpoint
from rcm_core.critic import CriticConfig, MatchingCritic, SpeakerMemory
from rcm_core.model import Attention, Navigator, NavigatorConfig
from rcm_core.rollout import Rollout
from rcm_core.vocabulary import EOS, PAD, UNK, Vocabulary, load_glove, tokenize
from rcm_trainer.reinforce import advantages, discounted_returns, extrinsic_rewards, reinforce_loss, returns

from rcm_trainer.config import RLConfig, load_config


def _rollout(distances: list[list[float]], final: list[float], active: list[list[bool]]) -> Rollout:
    ro = Rollout()
    ro.distance = [np.array(d, float) for d in distances]
    ro.final_distance = np.array(final, float)
    ro.active = [np.array(a) for a in active]
    return ro


def test_extrinsic_reward_and_returns_by_hand() -> None:
    # one episode: D = 6, 4, 5 before its three actions, 2 after (within 3 m: success bonus on the last)
    # the second ends after one action at D = 7 -> 8 (no success)
    ro = _rollout([[6, 7], [4, 8], [5, 8]], [2, 8], [[True, True], [True, False], [True, False]])
    r = extrinsic_rewards(ro, 3.0)
    np.testing.assert_allclose(r[:, 0], [2, -1, 3 + 1])
    np.testing.assert_allclose(r[:, 1], [-1, 0, 0])
    ret = discounted_returns(r, np.stack(ro.active), 0.95)
    np.testing.assert_allclose(ret[:, 0], [2 + 0.95 * (-1 + 0.95 * 4), -1 + 0.95 * 4, 4])
    np.testing.assert_allclose(ret[:, 1], [-1, 0, 0])


def test_success_bonus_uses_at_most_three_metres() -> None:
    ro = _rollout([[5.0]], [3.0], [[True]])
    assert extrinsic_rewards(ro, 3.0)[0, 0] == pytest.approx(2.0 + 1.0)  # D <= 3 m (the paper's <=)


def test_advantage_mixes_intrinsic_reward_and_baseline() -> None:
    ro = _rollout([[6, 7], [4, 8], [5, 8]], [2, 8], [[True, True], [True, False], [True, False]])
    r_intr = np.array([0.5, 0.1])
    cfg = RLConfig(baseline=False)
    a = advantages(ro, r_intr, cfg)
    ret = discounted_returns(extrinsic_rewards(ro, 3.0), np.stack(ro.active), 0.95)
    np.testing.assert_allclose(a[:, 0], ret[:, 0] + 2.0 * 0.5)
    np.testing.assert_allclose(a[:, 1], [ret[0, 1] + 2.0 * 0.1, 0, 0])
    only_extr = advantages(ro, r_intr, RLConfig(baseline=False, intrinsic=False))
    np.testing.assert_allclose(only_extr, ret * np.stack(ro.active))
    base = advantages(ro, r_intr, RLConfig(baseline=True))
    np.testing.assert_allclose(base[0], a[0] - a[0].mean())  # step 0: both active
    np.testing.assert_allclose(base[1:, 0], 0.0)  # a lone active episode has nothing to compare with
    norm = advantages(ro, r_intr, RLConfig(baseline=True, normalize=True))
    active = np.stack(ro.active)
    np.testing.assert_allclose(norm, base / base[active].std())
    assert norm[active].std() == pytest.approx(1.0) and (norm[~active] == 0).all()


def test_a_learned_value_replaces_the_batch_mean_and_learns_the_returns() -> None:
    from rcm_trainer.reinforce import ValueBaseline, value_step

    ro = _rollout([[6, 7], [4, 8], [5, 8]], [2, 8], [[True, True], [True, False], [True, False]])
    r_intr = np.array([0.5, 0.1])
    cfg = RLConfig(baseline=True)
    values = np.array([[1.0, -2.0], [0.5, 9.0], [3.0, 9.0]])  # V(s_t); inactive steps must not count
    a = advantages(ro, r_intr, cfg, values)
    np.testing.assert_allclose(a, (returns(ro, r_intr, cfg) - values) * np.stack(ro.active))
    # V regressed on fixed returns from fixed states: the squared error falls and V approaches R_t
    torch.manual_seed(0)
    ro.states = [torch.randn(2, 8) for _ in range(3)]
    value = ValueBaseline(8)
    opt = torch.optim.Adam(value.parameters(), lr=1e-2)
    target = returns(ro, r_intr, cfg)
    first = value_step(value, opt, ro, target)[1]
    for _ in range(300):
        v, last = value_step(value, opt, ro, target)
    assert last < 0.01 * first
    active = np.stack(ro.active)
    np.testing.assert_allclose(v[active], target[active], atol=0.05)
    assert (v[~active] == 0).all()


def test_rl_with_the_value_baseline_trains_on_the_tiny_world(tiny_world: Path, tiny_models: dict,
                                                            tmp_path: Path) -> None:
    from rcm_trainer.context import Context
    from rcm_trainer.reinforce import train_rl

    ctx = Context.create(small_config(tiny_world, tmp_path, "rl.iterations=6", "rl.value_baseline=true",
                                      "common.eval_every=3"))
    nav, critic = ctx.load_navigator(tiny_models["navigator"]), ctx.load_critic(tiny_models["critic"])
    result = train_rl(ctx, nav, critic, "rl_value")
    assert result.iterations == 6
    logged = [json.loads(line) for line in (tmp_path / "rl_value.log.jsonl").read_text().splitlines()]
    losses = [r["value_loss"] for r in logged if "value_loss" in r]
    assert len(losses) == 6 and all(math.isfinite(v) and v > 0 for v in losses)


def test_the_group_baseline_is_the_mean_of_the_instructions_other_samples() -> None:
    # two instructions, two samples each (episodes 0, 1 and 2, 3); sample 3 stops after one action
    ro = _rollout([[6, 7, 5, 5], [4, 8, 4, 5], [5, 8, 3, 5]], [2, 8, 2, 5],
                  [[True, True, True, True], [True, True, True, False], [True, False, True, False]])
    r_intr = np.array([0.5, 0.1, 0.3, 0.9])
    cfg = RLConfig(group_size=2)
    a = returns(ro, r_intr, cfg)
    got = advantages(ro, r_intr, cfg)
    np.testing.assert_allclose(got[0], [a[0, 0] - a[0, 1], a[0, 1] - a[0, 0], a[0, 2] - a[0, 3], a[0, 3] - a[0, 2]])
    np.testing.assert_allclose(got[1], [a[1, 0] - a[1, 1], a[1, 1] - a[1, 0],
                                        a[1, 2] - (a[1, 0] + a[1, 1] + a[1, 2]) / 3, 0])  # alone: the batch mean
    np.testing.assert_allclose(got[2], [a[2, 0] - (a[2, 0] + a[2, 2]) / 2, 0, a[2, 2] - (a[2, 0] + a[2, 2]) / 2, 0])
    # a reward that depends on the instruction alone cancels wherever a sample has a partner walking;
    # the batch mean keeps it
    offset = np.array([5.0, 5.0, -3.0, -3.0])
    shifted = advantages(ro, r_intr + offset, cfg)
    np.testing.assert_allclose(shifted[0], got[0])
    np.testing.assert_allclose(shifted[1, :2], got[1, :2])
    assert not np.allclose(advantages(ro, r_intr + offset, RLConfig())[0], advantages(ro, r_intr, RLConfig())[0])


def test_rl_samples_each_instruction_group_size_times(tiny_world: Path, tiny_models: dict, tmp_path: Path,
                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    from rcm_trainer.context import Context

    from rcm_trainer import reinforce

    ctx = Context.create(small_config(tiny_world, tmp_path, "rl.iterations=2", "rl.group_size=4",
                                      "common.eval_every=2"))
    seen: list[list[str]] = []
    real = reinforce.critic_scores

    def spy(ctx_, critic_, inputs, instructions):  # R_intr is computed for every sampled batch
        seen.append(list(instructions))
        return real(ctx_, critic_, inputs, instructions)

    monkeypatch.setattr(reinforce, "critic_scores", spy)
    nav, critic = ctx.load_navigator(tiny_models["navigator"]), ctx.load_critic(tiny_models["critic"])
    assert reinforce.train_rl(ctx, nav, critic, "rl_group").iterations == 2
    assert len(seen) == 2
    for words in seen:
        assert len(words) == ctx.cfg.common.batch_size
        groups = [words[i:i + 4] for i in range(0, len(words), 4)]
        assert all(len(set(g)) == 1 for g in groups) and len({g[0] for g in groups}) > 1
    with pytest.raises(ValueError, match="group_size=3"):  # refused when the config loads, before any stage
        small_config(tiny_world, tmp_path, "rl.group_size=3")
    with pytest.raises(ValueError, match="group_size=0"):
        small_config(tiny_world, tmp_path, "rl.group_size=0")


def test_rl_step_adds_the_supervised_loss_at_sl_weight(tiny_world: Path, tiny_models: dict, tmp_path: Path) -> None:
    from rcm_trainer.context import Context
    from rcm_trainer.reinforce import rl_loss
    from rcm_trainer.supervised import sl_loss

    ctx = Context.create(small_config(tiny_world, tmp_path))
    nav, critic = ctx.load_navigator(tiny_models["navigator"]).eval(), ctx.load_critic(tiny_models["critic"])
    agent, batch = ctx.agent(nav), ctx.dataset.splits["train"][:8]  # eval mode: no dropout draws

    def loss(sl_weight: float) -> float:
        cfg = replace(ctx.cfg.rl, sl_weight=sl_weight)
        value, info = rl_loss(ctx, agent, critic, batch, torch.Generator().manual_seed(3), cfg)
        assert 0.0 <= info["train_success"] <= 1.0 and "r_intr" in info
        return value.item()

    sl = sl_loss(agent, ctx, batch).item()
    assert sl > 0
    assert loss(0.5) - loss(0.0) == pytest.approx(0.5 * sl, rel=1e-4, abs=1e-5)


@pytest.mark.parametrize("item, message", [("common.batch_size=0", "common.batch_size must be in 1..4096, got 0"),
                                           ("common.batch_size=5000", "common.batch_size must be in 1..4096"),
                                           ("common.max_steps=0", "common.max_steps must be in 1..1000, got 0"),
                                           ("common.lanes=0", "common.lanes must be in 1..16, got 0")])
def test_sizes_out_of_range_are_refused_when_the_config_loads(item: str, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        load_config(sets=[item])


def test_reinforce_loss_is_minus_advantage_times_log_prob() -> None:
    ro = _rollout([[1, 1]], [1, 1], [[True, True]])
    lp = torch.tensor([-0.5, -2.0], requires_grad=True)
    ro.log_prob = [lp]
    loss = reinforce_loss(ro, np.array([[2.0, -1.0]]), torch.device("cpu"))
    assert float(loss.detach()) == pytest.approx(-(2.0 * -0.5 + -1.0 * -2.0) / 2)
    loss.backward()
    np.testing.assert_allclose(lp.grad.numpy(), [-1.0, 0.5])


def test_attention_by_hand() -> None:
    att = Attention(2, 2, 2)
    with torch.no_grad():
        att.w_q.weight.copy_(torch.eye(2))
        att.w_x.weight.copy_(torch.eye(2))
    q = torch.tensor([[1.0, 0.0]])
    x = torch.tensor([[[1.0, 0.0], [0.0, 1.0], [2.0, 0.0]]])
    with torch.no_grad():
        out, w = att(q, x, torch.tensor([[True, True, False]]))
    e = math.exp(1.0)
    np.testing.assert_allclose(w[0].numpy(), [e / (e + 1), 1 / (e + 1), 0.0], rtol=1e-6)
    np.testing.assert_allclose(out[0].numpy(), [e / (e + 1), 1 / (e + 1)], rtol=1e-6)


def _tiny_critic(vocab_size: int = 9, d: int = 4) -> MatchingCritic:
    torch.manual_seed(0)
    return MatchingCritic(CriticConfig(vocab_size, d, 8, 16, 8, 16, 16, 0.0)).eval()


def test_intrinsic_reward_is_length_normalised_probability() -> None:
    critic = _tiny_critic()
    panos, acts = torch.randn(2, 3, 36, 132), torch.randn(2, 3, 132)
    steps = torch.tensor([3, 2])
    tokens = torch.tensor([[4, 5, 6, EOS], [7, EOS, PAD, PAD]])
    lengths = torch.tensor([4, 2])
    with torch.no_grad():
        logp = critic.token_log_probs(panos, acts, steps, tokens, lengths)
        r = critic.intrinsic_reward(panos, acts, steps, tokens, lengths)
        loss = critic.loss(panos, acts, steps, tokens, lengths)
    assert (logp[1, 2:] == 0).all() and (logp[:, :2] < 0).all()
    np.testing.assert_allclose(r.numpy(), [math.exp(float(logp[0].sum()) / 4), math.exp(float(logp[1].sum()) / 2)],
                               rtol=1e-5)
    assert ((r > 0) & (r < 1)).all()
    assert float(loss) == pytest.approx(-float(logp.sum()) / 6, rel=1e-5)
    # steps beyond a trajectory's length do not change its reward (masked)
    panos2 = panos.clone()
    panos2[1, 2] = 100.0
    with torch.no_grad():
        assert float(critic.intrinsic_reward(panos2, acts, steps, tokens, lengths)[1]) == pytest.approx(float(r[1]))


def test_view_context_critic_reads_the_views_masks_padding_and_round_trips(tiny_world: Path, tmp_path: Path) -> None:
    from rcm_trainer.context import Context
    from rcm_trainer.critic_stage import pretrain_critic

    torch.manual_seed(0)
    plain = MatchingCritic(CriticConfig(9, 4, 8, 16, 8, 16, 16, 0.0))
    viewing = MatchingCritic(CriticConfig(9, 4, 8, 16, 8, 16, 16, 0.0, view_context=True)).eval()
    assert not any(k.startswith("view_attention") for k in plain.state_dict())  # old checkpoints still fit
    panos, acts = torch.randn(2, 3, 36, 132), torch.randn(2, 3, 132)
    steps, lengths = torch.tensor([3, 2]), torch.tensor([4, 2])
    tokens = torch.tensor([[4, 5, 6, EOS], [7, EOS, PAD, PAD]])
    with torch.no_grad():
        r = viewing.intrinsic_reward(panos, acts, steps, tokens, lengths)
        padded = panos.clone()
        padded[1, 2] = 100.0  # a step beyond trajectory 1's length: masked in both attentions
        assert float(viewing.intrinsic_reward(padded, acts, steps, tokens, lengths)[1]) == pytest.approx(float(r[1]))
        # the views reach the words directly: with the decoder state's and the trajectory states'
        # shares of the read zeroed, changing one view of a valid step still changes the reward
        viewing.projection[0].weight[:, :32] = 0.0
        base = viewing.intrinsic_reward(panos, acts, steps, tokens, lengths)
        seen = panos.clone()
        seen[0, 1, 7] += 5.0
        assert float(viewing.intrinsic_reward(seen, acts, steps, tokens, lengths)[0]) != pytest.approx(float(base[0]))
        spoken = viewing.generate(panos, acts, steps, max_len=6, eos=EOS)
    assert spoken.shape[0] == 2 and spoken.shape[1] <= 6
    ctx = Context.create(small_config(tiny_world, tmp_path, "critic.iterations=4", "common.eval_every=2",
                                      "critic.view_context=true"))
    critic, info = pretrain_critic(ctx)
    assert critic.cfg.view_context and math.isfinite(info["val_seen_perplexity"])
    ctx.save(tmp_path / "critic.pt", "critic", critic)
    loaded = ctx.load_critic(tmp_path / "critic.pt")
    assert loaded.cfg.view_context
    for a, b in zip(critic.state_dict().values(), loaded.state_dict().values()):
        assert torch.equal(a, b)


def test_navigator_masks_padding_and_both_variants_run() -> None:
    for cross in (True, False):
        torch.manual_seed(0)
        nav = Navigator(NavigatorConfig(9, 4, 8, 16, 16, 8, 8, 8, 8, 0.0, cross_modal=cross)).eval()
        instruction = nav.encode(torch.tensor([[4, 5, EOS]]), torch.tensor([3]))
        state = nav.init_state(1, torch.device("cpu"))
        cand = torch.randn(1, 4, 132)
        mask = torch.tensor([[True, True, True, False]])
        logits, _ = nav.step(instruction, torch.randn(1, 36, 132), cand, mask, torch.zeros(1, 132), state)
        assert logits.shape == (1, 4) and torch.isinf(logits[0, 3]) and torch.isfinite(logits[0, :3]).all()
    assert not hasattr(nav, "visual_attention") or nav.visual_attention is None


def test_tokenizer_vocabulary_and_truncation() -> None:
    vocab = Vocabulary.build(["walk to the sofa", "walk to the door", "the sofa"], min_count=2)
    assert vocab.words[:4] == ["<PAD>", "<UNK>", "<BOS>", "<EOS>"]
    assert set(vocab.words[4:]) == {"walk", "to", "the", "sofa"}
    assert vocab.encode("Walk to the door!") == [vocab.index["walk"], vocab.index["to"], vocab.index["the"], UNK,
                                                 vocab.index["!"] if "!" in vocab.index else UNK, EOS]
    long = " ".join(["walk"] * 200)
    assert len(vocab.encode(long)) == 80 and vocab.encode(long)[-1] == EOS
    assert tokenize("Go\x07 past — the café.") == ["go", "past", "the", "caf", "."]
    with pytest.raises(ValueError, match="must start with"):
        Vocabulary(["a", "b"])


def test_glove_loading_and_errors(tmp_path: Path) -> None:
    vocab = Vocabulary.build(["walk to the sofa"], min_count=1)
    good = tmp_path / "glove.txt"
    good.write_text("sofa 1 2 3\nzebra 4 5 6\n")
    table = load_glove(good, vocab, 3)
    np.testing.assert_array_equal(table[vocab.index["sofa"]], [1, 2, 3])
    assert (table[PAD] == 0).all()
    with pytest.raises(FileNotFoundError, match="GloVe file not found"):
        load_glove(tmp_path / "missing.txt", vocab, 3)
    bad = tmp_path / "bad.txt"
    bad.write_text("sofa 1 2\n")
    with pytest.raises(ValueError, match="line 1: expected a word and 3 numbers"):
        load_glove(bad, vocab, 3)
    bad.write_text("sofa 1 x 3\n")
    with pytest.raises(ValueError, match="not a number"):
        load_glove(bad, vocab, 3)


def test_a_write_killed_halfway_leaves_the_previous_state_file(tmp_path: Path, monkeypatch) -> None:
    """Stage state files and checkpoints are written whole or not at all: a sitting that ends while
    one is being written leaves the one before, which the next sitting resumes from."""
    from rcm_core.checkpoint import save_atomic

    path = tmp_path / "sl.state.pt"
    save_atomic({"iteration": 50}, path)

    def killed(obj, f) -> None:
        Path(f).write_bytes(b"half a file")
        raise KeyboardInterrupt

    monkeypatch.setattr(torch, "save", killed)
    with pytest.raises(KeyboardInterrupt):
        save_atomic({"iteration": 100}, path)
    monkeypatch.undo()
    assert torch.load(path, weights_only=True) == {"iteration": 50}


def test_checkpoint_round_trip_and_refusals(tmp_path: Path) -> None:
    vocab = Vocabulary.build(["walk to the sofa"], min_count=1)
    cfg = NavigatorConfig(len(vocab), 4, 8, 16, 16, 8, 8, 8, 8)
    nav = Navigator(cfg)
    path = tmp_path / "nav.pt"
    save_checkpoint(path, "navigator", nav, cfg, vocab)
    back, v2, blob = load_model(path, "navigator", Navigator, NavigatorConfig, feature_dim=4, vocab=vocab)
    assert v2 == vocab and blob["feature_dim"] == 4
    for a, b in zip(nav.state_dict().values(), back.state_dict().values()):
        assert torch.equal(a, b)
    with pytest.raises(CheckpointError, match="dimension 4, the data has 2048"):
        load_model(path, "navigator", Navigator, NavigatorConfig, feature_dim=2048)
    with pytest.raises(CheckpointError, match="holds a 'navigator' model, expected 'critic'"):
        load_model(path, "critic", MatchingCritic, CriticConfig)
    with pytest.raises(CheckpointError, match="vocabulary"):
        load_model(path, "navigator", Navigator, NavigatorConfig, vocab=Vocabulary.build(["x y"], 1))
    evil = tmp_path / "evil.pt"
    torch.save({"format": "rcm-checkpoint/1", "obj": Path("x")}, evil)  # an arbitrary object: no unpickling
    with pytest.raises(CheckpointError, match="not a readable checkpoint"):
        load_model(evil, "navigator", Navigator, NavigatorConfig)
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="junk.pt"):
        load_model(tmp_path / "junk.pt", "navigator", Navigator, NavigatorConfig)
    # a checkpoint from a newer version (a config field this one lacks) or with a field missing
    blob = torch.load(path, weights_only=True)
    blob["config"]["future_switch"] = True
    torch.save(blob, tmp_path / "newer.pt")
    with pytest.raises(CheckpointError, match=r"newer.pt: .*\(future_switch\): it was written by a newer version"):
        load_model(tmp_path / "newer.pt", "navigator", Navigator, NavigatorConfig)
    del blob["config"]["future_switch"], blob["config"]["vocab_size"]
    torch.save(blob, tmp_path / "partial.pt")
    with pytest.raises(CheckpointError, match="partial.pt: its model config does not fit"):
        load_model(tmp_path / "partial.pt", "navigator", Navigator, NavigatorConfig)


def test_config_overrides_and_errors(tmp_path: Path) -> None:
    cfg = load_config(None, ["rl.delta=3", "rl.intrinsic=false", "common.data=x"])
    assert cfg.rl.delta == 3.0 and cfg.rl.intrinsic is False and cfg.common.data == "x"
    with pytest.raises(ValueError, match="known stage and key"):
        load_config(None, ["rl.nope=1"])
    y = tmp_path / "c.yaml"
    y.write_text("sil:\n  samples: 4\n")
    assert load_config(y).sil.samples == 4
    y.write_text("bogus:\n  a: 1\n")
    with pytest.raises(ValueError, match="unknown stage 'bogus'"):
        load_config(y)


def test_sil_exploration_never_reads_paths_or_goals(tiny_world: Path, tmp_path: Path) -> None:
    from rcm_core.dataset import Episode
    from rcm_trainer.context import Context
    from rcm_trainer.sil import explore

    ctx = Context.create(small_config(tiny_world, tmp_path))
    nav, critic = ctx.new_navigator(), ctx.new_critic()
    eps = ctx.dataset.splits["val_unseen"]
    rng = np.random.default_rng(1)
    graph_ids = {e.scan: ctx.dataset.graph(e.scan).ids for e in eps}
    scrambled = [Episode(e.instr_id, e.path_id, e.scan,
                         (e.start, *[str(rng.choice(graph_ids[e.scan])) for _ in range(3)]), e.heading, e.instruction)
                 for e in eps]
    stripped = [Episode(e.instr_id, e.path_id, e.scan, (e.start,), e.heading, e.instruction) for e in eps]
    a = explore(ctx, nav, critic, eps, 3, seed=5)
    b = explore(ctx, nav, critic, scrambled, 3, seed=5)
    c = explore(ctx, nav, critic, stripped, 3, seed=5)
    assert a.keys() == b.keys() == c.keys() == {e.instr_id for e in eps}
    for k in a:
        assert a[k].actions == b[k].actions == c[k].actions and a[k].score == b[k].score == c[k].score
        assert a[k].episode.goal is None  # what the buffer keeps has no goal either
    assert len({v.actions for v in a.values()}) > 1


def test_a_loaded_critic_is_frozen_and_speaks_augmentation_without_dropout(tiny_world: Path, tiny_models: dict,
                                                                            tmp_path: Path) -> None:
    """`rcm_train supervised --critic C` once spoke its augmentation through the speaker's dropout (a
    loaded critic was in training mode): the speech must not depend on the mode the critic comes in."""
    from rcm_trainer.augment import augmented_episodes
    from rcm_trainer.context import Context

    ctx = Context.create(small_config(tiny_world, tmp_path, "augment.paths_per_house=3"))
    loaded = ctx.load_critic(tiny_models["critic"])
    assert not loaded.training and not any(p.requires_grad for p in loaded.parameters())
    speech = [e.instruction for e in augmented_episodes(ctx, loaded)]
    training_mode = ctx.load_critic(tiny_models["critic"]).train()
    torch.manual_seed(1)  # dropout would draw other masks than the first call's
    assert [e.instruction for e in augmented_episodes(ctx, training_mode)] == speech
    assert training_mode.training  # the caller's mode is given back


def test_augmentation_is_read_back_from_its_cache_only_for_the_same_speech(tiny_world: Path, tiny_models: dict,
                                                                            tmp_path: Path,
                                                                            monkeypatch: pytest.MonkeyPatch) -> None:
    """A resumed `rcm_train supervised --critic` or `rl --augment` reads the spoken episodes back instead
    of speaking for minutes again; another speaker, other settings or a broken file speak anew."""
    from rcm_core.critic import MatchingCritic
    from rcm_trainer.augment import speech
    from rcm_trainer.context import Context

    ctx = Context.create(small_config(tiny_world, tmp_path, "augment.paths_per_house=3"))
    critic = ctx.load_critic(tiny_models["critic"])
    cache = tmp_path / "augment.cache.json"
    spoken, earlier = speech(ctx, critic, cache=cache)
    assert spoken and earlier == 0.0 and cache.exists()
    real = MatchingCritic.generate
    calls: list[int] = []

    def counting(self, *args, **kwargs):
        calls.append(1)
        return real(self, *args, **kwargs)

    monkeypatch.setattr(MatchingCritic, "generate", counting)
    again, earlier = speech(ctx, critic, cache=cache)
    assert again == spoken and earlier > 0.0 and not calls  # read back, with the seconds speaking took
    other = ctx.new_critic().eval()  # another speaker: spoken anew
    assert speech(ctx, other, cache=cache)[1] == 0.0 and calls
    calls.clear()
    more = Context.create(small_config(tiny_world, tmp_path, "augment.paths_per_house=2"))
    assert speech(more, other, cache=cache)[1] == 0.0 and calls  # other settings: spoken anew
    calls.clear()
    cache.write_text("{not json")
    assert speech(more, other, cache=cache)[1] == 0.0 and calls  # a broken file: spoken over
    assert speech(more, other, cache=cache)[1] > 0.0


def test_stages_train_on_the_tiny_world(tiny_world: Path, tmp_path: Path) -> None:
    from rcm_trainer.augment import augmented_episodes
    from rcm_trainer.context import Context
    from rcm_trainer.critic_stage import pretrain_critic
    from rcm_trainer.reinforce import train_rl
    from rcm_trainer.sil import train_sil
    from rcm_trainer.supervised import train_supervised

    cfg = small_config(tiny_world, tmp_path, "critic.iterations=10", "critic.lr=3e-3", "supervised.iterations=6",
                       "rl.iterations=4",
                       "sil.iterations=3", "sil.samples=2", "augment.paths_per_house=3", "common.eval_every=3")
    ctx = Context.create(cfg)
    critic, info = pretrain_critic(ctx)
    assert info["val_seen_perplexity"] < len(ctx.vocab)  # learned something from the uniform start
    assert not any(p.requires_grad for p in critic.parameters())
    aug = augmented_episodes(ctx, critic)
    assert aug and all(e.instruction and e.goal for e in aug)
    nav = ctx.new_navigator()
    before = {k: v.clone() for k, v in nav.state_dict().items()}
    sl = train_supervised(ctx, nav, "sl", aug)
    assert sl.iterations >= 3 and (ctx.out / "sl.log.jsonl").exists()
    assert any(not torch.equal(before[k], v) for k, v in nav.state_dict().items()) or sl.best_iteration == 0
    rl = train_rl(ctx, nav, critic, "rl")
    assert np.isfinite(rl.best_score)
    result, explored = train_sil(ctx, nav, critic, "sil_unseen", "val_unseen")
    n = len(ctx.dataset.splits["val_unseen"])
    assert explored["explored"] == n and result.iterations == explored["iterations"] == round(12 * n / min(16, n))


def test_the_rl_command_trains_on_speaker_augmented_paths_only_with_augment(
        tiny_world: Path, tiny_models: dict, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """`rcm_train rl --augment` hands train_rl the paths --critic speaks (as the pipeline's RL stages get
    them); without the flag RL sees the train split alone."""
    import rcm_trainer.reinforce as reinforce
    from rcm_trainer.cli import main

    seen: list[int] = []
    houses: set[str] = set()
    real = reinforce.train_rl

    def spy(ctx, model, critic, stage, extra=None):
        seen.append(len(extra or []))
        houses.update(e.scan for s in ("train", "val_seen") for e in ctx.dataset.splits[s])
        assert all(e.instr_id.startswith("aug") and e.instruction and e.scan in houses for e in extra or [])
        return real(ctx, model, critic, stage, extra)

    monkeypatch.setattr(reinforce, "train_rl", spy)
    common = ["--data", str(tiny_world), "--set", "common.progress=false", "--set", "rl.iterations=1",
              "--set", "augment.paths_per_house=2", "--init", str(tiny_models["navigator"]),
              "--critic", str(tiny_models["critic"])]
    for flag in ([], ["--augment"]):
        out = tmp_path / ("aug" if flag else "plain")
        assert main(["rl", *common, *flag, "--out", str(out), "--save", str(out / "rl.pt")]) == 0
        assert (out / "rl.pt").exists()
    assert seen[0] == 0 and 0 < seen[1] <= 2 * len(houses)  # up to augment.paths_per_house per training house


def test_the_supervised_command_fine_tunes_a_navigator_from_init(
        tiny_world: Path, tiny_models: dict, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    """`rcm_train supervised --init N` starts from N's weights and architecture: its iteration-0
    evaluation is N's own, a few small steps stay near N, and a missing --init is one readable line."""
    from rcm_trainer.cli import main
    from rcm_trainer.context import Context

    nav = tiny_models["navigator"]
    common = ["--data", str(tiny_world), "--set", "common.progress=false", "--set", "common.eval_every=2",
              "--set", "supervised.iterations=2", "--set", "supervised.lr=1e-5", "--set", "common.ema_decay=0"]
    out = tmp_path / "ft"
    assert main(["supervised", "--policy", "seq2seq", "--init", str(nav), *common, "--out", str(out),
                 "--save", str(out / "sl.pt")]) == 0
    ctx = Context.create(small_config(tiny_world, tmp_path / "x"))
    start, tuned, fresh = ctx.load_navigator(nav), ctx.load_navigator(out / "sl.pt"), ctx.new_navigator()
    assert tuned.cfg == start.cfg and tuned.cfg.cross_modal  # --policy seq2seq does not rebuild it
    first = json.loads((out / "supervised.log.jsonl").read_text().splitlines()[0])
    own = ctx.evaluate_navigator(start, "val_unseen")[0]["spl"]
    assert first["iteration"] == 0 and first["val_spl"] == pytest.approx(own)

    def gap(a, b) -> float:
        return max(float((p - q).abs().max()) for p, q in zip(a.state_dict().values(), b.state_dict().values()))

    assert gap(tuned, start) < 1e-3 < gap(tuned, fresh)
    missing = tmp_path / "none.pt"
    argv = ["supervised", "--init", str(missing), *common, "--out", str(out), "--save", str(tmp_path / "y.pt")]
    assert main(argv) == 1
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and str(missing) in err and not (tmp_path / "y.pt").exists()


def test_near_misses_fail_from_the_same_start_and_train_the_critic(tiny_world: Path, tmp_path: Path) -> None:
    from rcm_core.conventions import SUCCESS_DISTANCE
    from rcm_trainer.context import Context
    from rcm_trainer.critic_stage import near_miss, pretrain_critic

    cfg = small_config(tiny_world, tmp_path, "critic.iterations=4", "critic.contrast_weight=1",
                       "critic.negatives=2", "common.eval_every=2")
    ctx = Context.create(cfg)
    rng = np.random.default_rng(0)
    for e in ctx.dataset.splits["train"][:30]:
        wrong = near_miss(ctx, e, rng)
        g = ctx.dataset.graph(e.scan)
        assert wrong.start == e.start and wrong.instruction == e.instruction and wrong.instr_id == e.instr_id
        assert g.distance(wrong.goal, e.goal) > SUCCESS_DISTANCE  # a navigator ending there fails
    critic, info = pretrain_critic(ctx)
    records = [json.loads(line) for line in (ctx.out / "critic.log.jsonl").read_text().splitlines()]
    trained = [r for r in records if "contrast" in r]
    assert len(trained) == 4 and all(math.isfinite(r["contrast"]) and r["contrast"] > 0 for r in trained)
    # two negatives: a critic that cannot tell them apart scores log 3; the loss is that order
    assert 0.3 < trained[0]["contrast"] < 3.0
    assert all(0.0 <= r["val_near_miss_win"] <= 1.0 for r in records if "val_near_miss_win" in r)


def test_the_critic_command_fine_tunes_a_speaker_and_keeps_the_best_near_miss_win(
        tiny_world: Path, tiny_models: dict, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    """`rcm_train critic --init C` starts from C's weights (its iteration-0 evaluation is C's own) and,
    with critic.select=near_miss_win, keeps the evaluation with the highest near-miss win, not the lowest
    perplexity; an unknown critic.select is refused naming the key."""
    from rcm_trainer.cli import main
    from rcm_trainer.context import Context
    from rcm_trainer.critic_stage import critic_perplexity

    out = tmp_path / "ft"
    args = ["critic", "--data", str(tiny_world), "--out", str(out), "--init", str(tiny_models["critic"]),
            "--save", str(out / "critic.pt"), "--set", "common.progress=false", "--set", "common.eval_every=2",
            "--set", "critic.iterations=4", "--set", "critic.patience=10", "--set", "critic.contrast_weight=1",
            "--set", "critic.select=near_miss_win", "--set", "common.ema_decay=0"]
    assert main(args) == 0
    info = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    records = [json.loads(line) for line in (out / "critic.log.jsonl").read_text().splitlines()]
    evals = {r["iteration"]: r for r in records if "val_near_miss_win" in r}
    assert sorted(evals) == [0, 2, 4]
    ctx = Context.create(small_config(tiny_world, tmp_path / "check"))
    start = critic_perplexity(ctx, ctx.load_critic(tiny_models["critic"]), ctx.dataset.splits["val_seen"])
    assert evals[0]["val_perplexity"] == pytest.approx(start["perplexity"], rel=1e-5)  # C's own weights
    best = max(evals, key=lambda i: (evals[i]["val_near_miss_win"], -i))
    assert info["kept_iteration"] == best and info["val_seen_near_miss_win"] == evals[best]["val_near_miss_win"]
    assert info["val_seen_perplexity"] == evals[best]["val_perplexity"]
    kept = critic_perplexity(ctx, ctx.load_critic(out / "critic.pt"), ctx.dataset.splits["val_seen"])
    assert kept["perplexity"] == pytest.approx(evals[best]["val_perplexity"], rel=1e-4)
    assert main([*args[:-4], "--set", "critic.select=auc"]) == 1
    assert "critic.select" in capsys.readouterr().err
    # critic.select_split names the split the kept score is measured on
    unseen = tmp_path / "ft_unseen"
    on_unseen = [a.replace(str(out), str(unseen)) for a in args] + ["--set", "critic.select_split=val_unseen"]
    assert main(on_unseen) == 0
    info = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    first = json.loads((unseen / "critic.log.jsonl").read_text().splitlines()[0])
    start = critic_perplexity(ctx, ctx.load_critic(tiny_models["critic"]), ctx.dataset.splits["val_unseen"])
    assert first["iteration"] == 0 and first["val_perplexity"] == pytest.approx(start["perplexity"], rel=1e-5)
    assert "val_unseen_near_miss_win" in info and "val_unseen_perplexity" in info
    assert main([*on_unseen, "--set", "critic.select_split=nowhere"]) == 1
    assert "critic.select_split 'nowhere'" in capsys.readouterr().err
    from rcm_trainer.critic_stage import pretrain_critic  # the pipeline's way in, without the command's check
    with pytest.raises(ValueError, match=r"critic.select_split 'nowhere': not a split"):
        pretrain_critic(Context.create(small_config(tiny_world, tmp_path / "bad", "critic.select_split=nowhere")))
    with pytest.raises(ValueError, match=r"common.select_split 'nowhere': not a split"):  # its twin, the same way
        Context.create(small_config(tiny_world, tmp_path / "bad2", "common.select_split=nowhere"))


def test_common_vocabulary_reads_a_checkpoints_words_on_data_with_other_words(
        tiny_world: Path, tiny_models: dict, tmp_path: Path) -> None:
    """common.vocabulary: every model reads the named checkpoint's vocabulary, not the one the data's
    training instructions give, so a speaker fine-tunes on a world with more words (those it lacks
    read as <UNK>). Without the key that checkpoint is refused; a missing file is refused naming it."""
    from rcm_core.checkpoint import CheckpointError
    from rcm_core.vocabulary import UNK
    from rcm_trainer.context import Context

    wide = Context.create(small_config(tiny_world, tmp_path / "wide", "common.min_word_count=1"))
    wide.save(tmp_path / "wide.pt", "critic", wide.new_critic())
    own = Context.create(small_config(tiny_world, tmp_path / "own"))
    assert len(own.vocab) < len(wide.vocab)  # the data's own vocabulary differs from the checkpoint's
    with pytest.raises(CheckpointError, match="vocabulary"):
        own.load_critic(tmp_path / "wide.pt")
    ctx = Context.create(small_config(tiny_world, tmp_path / "ft", f"common.vocabulary={tmp_path / 'wide.pt'}"))
    assert ctx.vocab == wide.vocab
    ctx.load_critic(tmp_path / "wide.pt")  # loads now
    narrow = Context.create(small_config(tiny_world, tmp_path / "n", f"common.vocabulary={tiny_models['critic']}"))
    rare = next(w for w in wide.vocab.words[4:] if w not in narrow.vocab.index)
    assert narrow.vocab.encode(rare)[0] == UNK
    with pytest.raises(CheckpointError, match="nowhere.pt: checkpoint not found"):
        Context.create(small_config(tiny_world, tmp_path / "x", f"common.vocabulary={tmp_path / 'nowhere.pt'}"))


def test_resume_continues_from_the_saved_state(tiny_world: Path, tmp_path: Path) -> None:
    from rcm_trainer.context import Context
    from rcm_trainer.supervised import train_supervised

    ctx = Context.create(small_config(tiny_world, tmp_path, "supervised.iterations=4", "common.eval_every=2",
                                      "supervised.patience=100"))
    ran = train_supervised(ctx, ctx.new_navigator(), "sl")
    first = (tmp_path / "sl.log.jsonl").read_text().count('"loss"')
    saved = torch.load(tmp_path / "sl.state.pt", weights_only=True)["seconds"]
    assert ran.resumed_seconds == 0.0 and 0.0 < saved <= ran.seconds
    ctx.cfg.supervised.iterations = 6
    res = train_supervised(ctx, ctx.new_navigator(), "sl")
    lines = (tmp_path / "sl.log.jsonl").read_text().count('"loss"')
    assert first == 4 and lines == 6 and res.iterations == 6  # two more, not six again
    # the stage's seconds count the first invocation's too
    assert res.resumed_seconds == pytest.approx(saved) and res.seconds > saved
    again = train_supervised(ctx, ctx.new_navigator(), "sl")  # a finished stage resumes as finished
    assert again.iterations == 6 and (tmp_path / "sl.log.jsonl").read_text().count('"loss"') == 6


@pytest.mark.parametrize("stage", ["supervised", "critic", "rl"])
def test_a_resumed_stage_draws_what_an_uninterrupted_one_draws(stage: str, tiny_world: Path, tmp_path: Path) -> None:
    """The stage's own streams (batches, dropout masks, near misses, the feedback sampler) are saved with
    its loop state: stopped at 4 and resumed to 6, a stage logs the losses of a run straight to 6."""
    from rcm_trainer.context import Context
    from rcm_trainer.critic_stage import pretrain_critic
    from rcm_trainer.reinforce import train_rl
    from rcm_trainer.supervised import train_supervised

    sets = ["common.eval_every=2", "common.ema_decay=0", f"{stage}.patience=100", "supervised.feedback=sample",
            "supervised.env_dropout=0.3", "critic.env_dropout=0.3", "critic.contrast_weight=1", "rl.intrinsic=false"]

    def run(out: Path, iterations: int) -> None:
        ctx = Context.create(small_config(tiny_world, out, f"{stage}.iterations={iterations}", *sets))
        if stage == "supervised":
            train_supervised(ctx, ctx.new_navigator(), stage)
        elif stage == "rl":
            train_rl(ctx, ctx.new_navigator(), None, stage)
        else:
            pretrain_critic(ctx, stage)

    def losses(out: Path) -> list[float]:
        return [json.loads(line)["loss"] for line in (out / f"{stage}.log.jsonl").read_text().splitlines()
                if '"loss"' in line]

    run(tmp_path / "straight", 6)
    run(tmp_path / "resumed", 4)
    run(tmp_path / "resumed", 6)
    straight, resumed = losses(tmp_path / "straight"), losses(tmp_path / "resumed")
    assert len(straight) == len(resumed) == 6
    assert resumed == pytest.approx(straight, rel=1e-5)
    assert resumed[4:] != pytest.approx(straight[:2], rel=1e-3)  # not the first batches again


def test_a_stage_that_early_stopping_ended_resumes_as_ended(tiny_world: Path, tmp_path: Path,
                                                             monkeypatch: pytest.MonkeyPatch) -> None:
    from rcm_trainer.context import Context

    from rcm_trainer import supervised

    scores = iter([0.5, 0.4, 0.3, 0.2])  # worse at every evaluation: patience 2 stops at iteration 4
    monkeypatch.setattr(supervised, "selection_score", lambda ctx, model: {"spl": next(scores)})
    ctx = Context.create(small_config(tiny_world, tmp_path, "supervised.iterations=10", "common.eval_every=2",
                                      "supervised.patience=2"))
    ran = supervised.train_supervised(ctx, ctx.new_navigator(), "sl")
    assert ran.iterations == 4 and ran.best_iteration == 0
    steps = (tmp_path / "sl.log.jsonl").read_text().count('"loss"')
    again = supervised.train_supervised(ctx, ctx.new_navigator(), "sl")
    assert steps == 4 and again.iterations == 4 and again.best_iteration == 0
    assert (tmp_path / "sl.log.jsonl").read_text().count('"loss"') == steps  # not one step more


DDP_SCRIPT = """
import sys, torch
import torch.distributed as dist
sys.path[:0] = sys.argv[3].split(':')
from conftest import small_config
from rcm_core.rollout import NavigatorAgent
from rcm_trainer.context import Context, batches, fit
from rcm_trainer.supervised import sl_loss
dist.init_process_group('gloo')
ctx = Context.create(small_config(sys.argv[1], sys.argv[2], 'common.threads=1'))
torch.manual_seed(dist.get_rank())  # different initial weights: rank 0's are broadcast
nav = ctx.new_navigator()
agent = NavigatorAgent(nav, ctx.vocab)
it = batches(ctx.dataset.splits['train'], 8, ctx.rng('sl'))  # each rank draws its own batches
fit(ctx, 'sl', nav, 1e-3, 4, 100, lambda _: (sl_loss(agent, ctx, next(it)), {}), None, 'spl')
init = {}
torch.save({'final': nav.state_dict(), 'init': init}, f'{sys.argv[2]}/rank{dist.get_rank()}.pt')
dist.barrier()  # as rcm_train does: no rank tears gloo down while the other still finishes its last exchange
dist.destroy_process_group()
"""


def test_data_parallel_two_cpu_processes_train_and_agree(tiny_world: Path, tmp_path: Path) -> None:
    script = tmp_path / "ddp_train.py"
    script.write_text(DDP_SCRIPT)
    here = str(Path(__file__).parent)
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    run = subprocess.run([sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2", "--master_port",
                          str(29500 + os.getpid() % 1000), str(script), str(tiny_world), str(tmp_path),
                          os.pathsep.join([here, *os.environ.get("PYTHONPATH", "").split(os.pathsep)])],
                         env=env, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-3000:]
    r0, r1 = (torch.load(tmp_path / f"rank{i}.pt", weights_only=True) for i in (0, 1))
    for k in r0["final"]:
        assert torch.equal(r0["final"][k], r1["final"][k]), k  # the ranks agree exactly
    from rcm_trainer.context import Context
    fresh = Context.create(small_config(tiny_world, tmp_path / "fresh"))
    torch.manual_seed(0)
    init = fresh.new_navigator().state_dict()  # rank 0's initial weights
    assert any(not torch.equal(r0["final"][k], init[k]) for k in init)  # and they trained


def test_small_config_helper_keeps_paper_defaults_elsewhere() -> None:
    cfg = load_config()
    assert (cfg.model.hidden, cfg.model.embedding_dim) == (512, 300)
    assert cfg.model.dropout == 0.2  # the navigator's: a measured deviation (README, pipeline v7)
    # the speaker's: measured deviations too (docs/experiments.md, v33 and pipeline v15)
    assert (cfg.critic.dropout, cfg.critic.weight_decay, cfg.critic.iterations) == (0.2, 0.0, 1000)
    assert (cfg.rl.gamma, cfg.rl.delta, cfg.sil.samples, cfg.supervised.weight_decay) == (0.95, 2.0, 10, 5e-4)
    assert replace(cfg.rl, lr=1e-5).lr == 1e-5


def test_gap_finding_needs_a_gap_to_shrink() -> None:
    from rcm_trainer.report import findings
    rows = ("RCM", "- extrinsic reward (pure SL)", "- cross-modal reasoning", "- intrinsic reward",
            "RCM + SIL (train)", "RCM + SIL (unseen)", "Random")

    def agg(rcm: tuple[float, float], sil: tuple[float, float]) -> dict:
        out = {r: {s: {"success": (0.2, 0.0), "path_length": (9.0, 0.0), "spl": (0.2, 0.0)}
                   for s in ("val_seen", "val_unseen", "test")} for r in rows}
        for row, (seen, unseen) in (("RCM", rcm), ("RCM + SIL (unseen)", sil)):
            out[row]["val_seen"]["success"], out[row]["val_unseen"]["success"] = (seen, 0.0), (unseen, 0.0)
        return out

    def gap(found: list[dict]) -> dict:
        return next(f for f in found if "gap" in f["finding"])
    assert gap(findings(agg((0.6, 0.3), (0.5, 0.4))))["holds"]  # 30 -> 10 points: the paper's case
    assert not gap(findings(agg((0.6, 0.3), (0.2, 0.6))))["holds"]  # overshoot by more than the gap
    no_gap = gap(findings(agg((0.17, 0.17), (0.14, 0.18))))
    assert not no_gap["holds"] and "no seen/unseen gap" in no_gap["measured"]


def test_pipeline_end_to_end_tables_plots_and_resume(tiny_world: Path, tmp_path: Path,
                                                     capsys: pytest.CaptureFixture) -> None:
    """`rcm_train pipeline` on the tiny world with a few iterations per stage: both tables with every row,
    the findings, the plots; run again, each seed is taken from its summary and the tables are identical."""
    from conftest import SMALL_MODEL
    from rcm_trainer.cli import main
    from rcm_trainer.pipeline import ABLATION_ROWS, COMPARISON_ROWS

    sets = [f"--set={s}" for s in (*SMALL_MODEL, "common.batch_size=16", "common.progress=false", "common.lanes=1",
                                   "common.eval_every=2", "critic.iterations=2", "supervised.iterations=2",
                                   "rl.iterations=2", "sil.iterations=2", "sil.explore_limit=8",
                                   "sil.unseen_passes=0", "augment.paths_per_house=2")]
    argv = ["pipeline", "--data", str(tiny_world), "--out", str(tmp_path / "runs"), "--seeds", "0", "1",
            "--results", str(tmp_path / "results"), *sets]
    assert main(argv) == 0
    tables = json.loads((tmp_path / "results" / "tables.json").read_text())
    assert tables["seeds"] == [0, 1]
    for row in ABLATION_ROWS:
        for split in ("val_seen", "val_unseen"):
            mean, std, n = tables["aggregate"][row][split]["success"]
            assert 0.0 <= mean <= 1.0 and std >= 0.0 and n == 2, (row, split)
    for row in COMPARISON_ROWS:
        assert "test" in tables["aggregate"][row], row
    assert len(tables["findings"]) == 6 and all(isinstance(f["holds"], bool) for f in tables["findings"])
    for png in ("training_curves.png", "intrinsic_reward_histogram.png", "episodes_val_unseen.png",
                "critic_roc_val_unseen.png"):
        assert (tmp_path / "results" / png).stat().st_size > 10_000, png
    first = (tmp_path / "results" / "tables.md").read_text()
    assert "| RCM | " in first and "| + beam search | " in first
    # the command is the one run, as a user types it, not how this process was launched
    assert f"rcm_train pipeline --data {tiny_world} --out {tmp_path / 'runs'} --seeds 0 1" in first
    assert "## Language use" in first and "| ROC AUC of R_intr (val_unseen) | " in first
    assert "| lanes | 1 | 1 |" in first and "| wall time of the invocation that finished the seed | " in first
    for row in ("RCM", "Speaker-Follower", "RCM + SIL (unseen)"):
        for summary in tables["per_seed"]:
            figures = summary["language"][row]["val_unseen"]
            assert all(0.0 <= figures[k] <= 1.0 for k in ("sr_own", "sr_other_path", "sr_no_vision",
                                                           "sr_names_swapped", "sr_turns_mirrored",
                                                           "paths_one_trajectory")), (row, figures)
    drawn = (tmp_path / "results" / "training_curves.png").stat().st_mtime_ns
    capsys.readouterr()
    main(argv)  # resumes: every seed from its summary.json, and the plots' inputs are unchanged
    assert (tmp_path / "results" / "tables.md").read_text() == first
    assert "plots up to date" in capsys.readouterr().out
    assert (tmp_path / "results" / "training_curves.png").stat().st_mtime_ns == drawn
    # without its summary a seed loads its stages from their checkpoints, which keep their seconds
    before = tables["per_seed"][0]["timings"]
    critic_before = tables["per_seed"][0]["stages"]["critic"]
    (tmp_path / "runs" / "seed0" / "summary.json").unlink()
    # `rcm_train progress` names the stages as the pipeline trains them: each one's checkpoint is there
    from rcm_trainer.stage_log import PIPELINE_STAGES
    assert all((tmp_path / "runs" / "seed0" / f"{stage}.pt").exists() for stage, _ in PIPELINE_STAGES)
    capsys.readouterr()
    assert main(["progress", "--out", str(tmp_path / "runs"), "--json", str(tmp_path / "progress.json"), *sets]) == 0
    seed0, seed1 = json.loads((tmp_path / "progress.json").read_text())
    assert seed1["finished"] and not seed0["finished"] and seed0["seconds_left_at_most"] == 0
    assert [p["name"] for p in seed0["phases"]] == [stage for stage, _ in PIPELINE_STAGES]
    assert all(p["done"] and p["iteration"] == 2 for p in seed0["phases"]), seed0["phases"]
    assert "seed0: every stage trained" in capsys.readouterr().out
    critic_pt = tmp_path / "runs" / "seed0" / "critic.pt"
    os.utime(critic_pt, ns=(critic_pt.stat().st_atime_ns, critic_pt.stat().st_mtime_ns + 1))  # one input changes
    main(argv)
    assert "plots drawn from seed 0's models" in capsys.readouterr().out
    resumed = json.loads((tmp_path / "runs" / "seed0" / "summary.json").read_text())
    again = resumed["timings"]
    for stage in ("critic pre-training", "sl_rcm", "sl_seq2seq", "rl_rcm", "sil_unseen_test"):
        assert again[stage] == pytest.approx(before[stage]) and before[stage] > 0, stage
    # and the loaded critic keeps its validation perplexity for the tables
    assert resumed["stages"]["critic"]["val_seen_perplexity"] == pytest.approx(critic_before["val_seen_perplexity"])
    row = next(r for r in (tmp_path / "results" / "tables.md").read_text().splitlines()
               if r.startswith("| val_seen perplexity |"))
    assert row.split("|")[2].strip() not in ("-", ""), row  # seed 0's cell
    # seeds trained in separate sittings: a seed with only its summary left (as committed under
    # results/) is aggregated, and the plots come from the first seed that still holds its models
    kept = tmp_path / "kept"
    (tmp_path / "runs" / "seed0").rename(kept)
    (tmp_path / "runs" / "seed0").mkdir()
    (kept / "summary.json").rename(tmp_path / "runs" / "seed0" / "summary.json")
    argv[argv.index("--results") + 1] = str(tmp_path / "res_b")
    assert main(argv) == 0
    timing = json.loads((tmp_path / "res_b" / "pipeline_time.json").read_text())
    assert timing["plots_seed"] == 1 and all(timing["wall_seconds_per_seed"][s] > 0 for s in ("0", "1"))
    assert json.loads((tmp_path / "res_b" / "tables.json").read_text())["aggregate"] == \
        json.loads((tmp_path / "results" / "tables.json").read_text())["aggregate"]
    assert (tmp_path / "res_b" / "training_curves.png").stat().st_size > 10_000
    for stale in ("rl_rcm.pt", "critic.pt"):  # no seed holds its models: the tables, and no plots
        (tmp_path / "runs" / "seed1" / stale).unlink()
    argv[argv.index("--results") + 1] = str(tmp_path / "res_c")
    assert main(argv) == 0
    assert json.loads((tmp_path / "res_c" / "pipeline_time.json").read_text())["plots_seed"] is None
    assert (tmp_path / "res_c" / "tables.md").exists() and not list((tmp_path / "res_c").glob("*.png"))
    # a fresh checkout: no run directory at all, the seeds' summaries kept in the results directory
    for seed in (0, 1):
        kept_summary = json.loads((tmp_path / "results" / f"seed{seed}" / "summary.json").read_text())
        assert kept_summary["seed"] == seed and kept_summary["selected"], seed  # with its early-stopping choices
    argv[argv.index("--out") + 1] = str(tmp_path / "fresh_runs")
    argv[argv.index("--results") + 1] = str(tmp_path / "results")
    committed = json.loads((tmp_path / "results" / "tables.json").read_text())
    (tmp_path / "results" / "notes.md").write_text("Seed 1's critic was paused for a CI run.\n")
    assert main(argv) == 0
    md = (tmp_path / "results" / "tables.md").read_text()
    assert "```\n\nSeed 1's critic was paused for a CI run.\n\n## Table 2" in md  # the notes, kept
    again = json.loads((tmp_path / "results" / "tables.json").read_text())
    assert again["aggregate"] == committed["aggregate"] and again["per_seed"] == committed["per_seed"]
    assert not list((tmp_path / "fresh_runs").glob("seed*/*.pt"))  # nothing was trained again
    # a kept seed of another configuration is not taken for this one: it is trained, and kept anew
    other = [*argv[:argv.index("--seeds")], "--seeds", "0", "--results", str(tmp_path / "results"), *sets,
             "--set=rl.iterations=3"]
    other[other.index("--out") + 1] = str(tmp_path / "other_runs")
    assert main(other) == 0
    assert (tmp_path / "other_runs" / "seed0" / "rl_rcm.pt").exists()
    retrained = json.loads((tmp_path / "results" / "seed0" / "summary.json").read_text())
    assert retrained["config"]["rl"]["iterations"] == 3 and kept_summary["config"]["rl"]["iterations"] == 2


def test_a_critic_checkpoint_without_its_figures_gets_them_from_its_stage_log(tmp_path: Path) -> None:
    from rcm_trainer.critic_stage import critic_info_from_log

    log = tmp_path / "critic.log.jsonl"
    assert critic_info_from_log(log) is None  # a critic copied in without its log
    lines = [{"stage": "critic", "iteration": 0, "val_perplexity": 600.0},
             {"stage": "critic", "iteration": 5, "loss": 2.0},
             {"stage": "critic", "iteration": 10, "val_perplexity": 4.5},
             {"stage": "critic", "iteration": 20, "val_perplexity": 4.7},
             {"stage": "other", "iteration": 99, "val_perplexity": 1.0}]
    log.write_text("\n".join(json.dumps(x) for x in lines) + '\n{"stage": "critic", "itera')  # cut short
    assert critic_info_from_log(log) == {"val_seen_perplexity": 4.5, "iterations": 20}
    log.write_text(json.dumps(lines[1]) + "\n")
    assert critic_info_from_log(log) is None  # no evaluation yet


def test_the_quick_schedule_shortens_every_stage_and_yields_to_set(capsys: pytest.CaptureFixture) -> None:
    from rcm_trainer.cli import main

    from rcm_trainer.config import SCHEDULES, TrainConfig

    default, quick = TrainConfig(), load_config(None, ["rl.iterations=7"], "quick")
    for stage in ("critic", "supervised", "sil"):
        assert getattr(quick, stage).iterations < getattr(default, stage).iterations / 5
    assert quick.rl.iterations == 7  # --set comes last
    assert set(SCHEDULES["quick"]) <= set(default.to_dict())
    assert main(["critic", "--schedule", "nope", "--save", "x.pt"]) == 1
    assert "--schedule 'nope'" in capsys.readouterr().err


def test_the_long_schedule_is_pipeline_v12s_command_line() -> None:
    """`--schedule long` stands for the --set values pipeline v12 recorded in its tables (all but
    common.*, which are the machine's), so the schedule reproduces what results/v12 reports."""
    import shlex

    from rcm_trainer.cli import _parser

    from rcm_trainer.config import TrainConfig

    tables = Path(__file__).resolve().parents[1] / "results/v12/tables.md"
    command = next(line for line in tables.read_text().splitlines() if line.startswith("rcm_train pipeline"))
    args = _parser().parse_args(shlex.split(command)[1:])  # read as the trainer's own command line reads it
    sets = [s for s in args.set if not s.startswith("common.")]
    long, by_hand = load_config(None, [], "long"), load_config(args.config, sets, args.schedule)
    assert long.to_dict() == by_hand.to_dict()
    assert long.to_dict() != TrainConfig().to_dict()
    assert load_config(None, ["supervised.iterations=5"], "long").supervised.iterations == 5  # --set comes last


def test_shipped_train_yaml_lists_the_defaults() -> None:
    import yaml

    from rcm_trainer.config import TrainConfig

    path = Path(__file__).resolve().parents[1] / "src" / "rcm_trainer" / "config" / "train.yaml"
    assert yaml.safe_load(path.read_text()) == TrainConfig().to_dict()


def test_student_forcing_learns_the_teacher_action_at_the_states_it_reaches(tiny_world: Path, tmp_path: Path) -> None:
    from rcm_core.conventions import STOP
    from rcm_trainer.context import Context
    from rcm_trainer.supervised import train_supervised

    ctx = Context.create(small_config(tiny_world, tmp_path, "common.precision=fp32"))
    nav = ctx.new_navigator()
    nav.eval()  # no dropout: the replayed decisions are the sampled ones
    agent = ctx.agent(nav)
    eps = ctx.dataset.splits["train"][:12]
    ro = agent.rollout(ctx.env, eps, "sample", generator=torch.Generator().manual_seed(3))
    seqs = ro.action_sequences()
    # the teacher's action at every state the sampled walk reached, from the environment itself
    obs, teacher = ctx.env.reset(eps), []
    for t in range(len(ro.active)):
        teacher.append(obs.teacher.copy())
        obs = ctx.env.step([s[t] if t < len(s) else STOP for s in seqs])
    replayed = agent.rollout(ctx.env, eps, "replay", replay=[[int(teacher[0][b])] for b in range(len(eps))])
    # replaying the teacher's actions from the start gives -log pi(a*_0 | s_0) at the first state
    first = torch.stack([ro.target_nll[0], replayed.target_nll[0]])
    assert torch.allclose(first[0], first[1], atol=1e-5)
    for t in range(len(ro.active)):
        on = torch.from_numpy(ro.active[t])
        same = on & torch.from_numpy(np.array([t < len(s) and s[t] == teacher[t][b] for b, s in enumerate(seqs)]))
        # where the sampled action is the teacher's, the student-forcing target is its own log prob
        assert torch.allclose(ro.target_nll[t][same], -ro.log_prob[t][same], atol=1e-5)
    assert any(len(s) and s != [int(a[b]) for a in teacher][:len(s)] for b, s in enumerate(seqs))  # it strayed
    ctx = Context.create(small_config(tiny_world, tmp_path / "sf", "supervised.feedback=sample",
                                      "supervised.iterations=6", "supervised.lr=1e-3"))
    result = train_supervised(ctx, ctx.new_navigator(), "sl_sample")
    losses = [r["loss"] for r in result.history if "loss" in r]
    assert result.iterations == 6 and np.isfinite(losses).all()


def test_mixed_feedback_is_teacher_plus_weighted_student_loss(tiny_world: Path, tmp_path: Path) -> None:
    from rcm_trainer.context import Context
    from rcm_trainer.supervised import sl_loss, train_supervised

    ctx = Context.create(small_config(tiny_world, tmp_path, "model.dropout=0"))
    agent = ctx.agent(ctx.new_navigator())
    batch = ctx.dataset.splits["train"][:8]

    def loss(feedback: str, weight: float = 0.5) -> float:  # with gradients: student forcing records its targets
        return float(sl_loss(agent, ctx, batch, feedback, torch.Generator().manual_seed(3), weight).detach())

    teacher, student = loss("teacher"), loss("sample")
    assert teacher != pytest.approx(student)  # the sampled walk leaves the reference path
    for w in (0.5, 2.0):
        assert loss("mixed", w) == pytest.approx(teacher + w * student, rel=1e-4)
    with pytest.raises(ValueError, match="supervised.feedback 'student'"):
        loss("student")
    ctx = Context.create(small_config(tiny_world, tmp_path / "mix", "supervised.feedback=mixed",
                                      "supervised.iterations=4", "supervised.lr=1e-3"))
    result = train_supervised(ctx, ctx.new_navigator(), "sl_mixed")
    assert result.iterations == 4 and np.isfinite([r["loss"] for r in result.history if "loss" in r]).all()


def test_roc_auc_is_the_share_of_correctly_ordered_pairs(tiny_world: Path, tiny_models: dict, tmp_path: Path) -> None:
    from rcm_trainer.context import Context
    from rcm_trainer.critic_check import critic_separation, roc_auc, roc_points

    rng = np.random.default_rng(0)
    scores = rng.integers(0, 6, 60).astype(float)  # many ties
    positive = rng.random(60) < 0.4
    pairs = [(p, n) for p in scores[positive] for n in scores[~positive]]
    brute = sum(1.0 if p > n else 0.5 if p == n else 0.0 for p, n in pairs) / len(pairs)
    assert roc_auc(scores, positive) == pytest.approx(brute)
    assert roc_auc([3.0, 2.0, 1.0], [True, False, False]) == 1.0 and roc_auc([1.0, 2.0], [True, False]) == 0.0
    assert np.isnan(roc_auc([1.0, 2.0], [True, True]))
    fpr, tpr = roc_points(scores, positive)
    assert (fpr[0], tpr[0], fpr[-1], tpr[-1]) == (0.0, 0.0, 1.0, 1.0)
    assert np.trapezoid(tpr, fpr) == pytest.approx(brute, abs=0.05)  # ties make the step curve differ slightly
    ctx = Context.create(small_config(tiny_world, tmp_path))
    check = critic_separation(ctx, ctx.load_navigator(tiny_models["navigator"]), ctx.load_critic(tiny_models["critic"]),
                              "val_unseen")
    assert check["episodes"] == len(ctx.dataset.splits["val_unseen"]) == len(check["scores"]) == len(check["results"])
    assert all(0.0 <= r <= 1.0 for r in check["scores"])
    assert check["successes"] == sum(check["success"])
    assert np.isnan(check["auc"]) or 0.0 <= check["auc"] <= 1.0
    assert np.isnan(check["auc_contrast"]) or 0.0 <= check["auc_contrast"] <= 1.0
    failures = check["episodes"] - check["successes"]
    assert failures > 0 and 0.0 <= check["reference_wins"] <= 1.0 and check["reference_gap"] >= 0.0


def _blind_critic(critic: MatchingCritic) -> MatchingCritic:
    """`critic` made blind to the path: it attends over zeros of the right shapes and starts its
    decoder from zeros, whatever the path."""
    hidden = critic.cfg.trajectory_hidden

    def encode_nothing(panoramas, actions, steps):
        b, t, v, d = panoramas.shape
        mask = torch.arange(t)[None, :] < steps[:, None]
        zeros = torch.zeros(b, hidden)
        if not critic.cfg.view_context:
            return SpeakerMemory(torch.zeros(b, t, hidden), mask), (zeros, zeros.clone())
        return SpeakerMemory(torch.zeros(b, t, hidden), mask, torch.zeros(b, t * v, d),
                             mask[:, :, None].expand(b, t, v).reshape(b, t * v)), (zeros, zeros.clone())

    critic.encode = encode_nothing
    return critic


def test_reference_wins_and_gap_are_zero_for_a_critic_blind_to_the_path(tiny_world: Path, tiny_models: dict,
                                                                    tmp_path: Path) -> None:
    """A critic whose trajectory encoding is zeros whatever the path scores the reference path and the
    failed one alike: no win and a zero gap; the trained critic's scores differ between them."""
    from rcm_trainer.context import Context
    from rcm_trainer.critic_check import critic_separation

    ctx = Context.create(small_config(tiny_world, tmp_path))
    nav = ctx.load_navigator(tiny_models["navigator"])
    blind = _blind_critic(ctx.load_critic(tiny_models["critic"]))
    check = critic_separation(ctx, nav, blind, "val_unseen")
    assert check["successes"] < check["episodes"]
    assert check["reference_wins"] == 0.0 and check["reference_gap"] < 1e-5
    trained = critic_separation(ctx, nav, ctx.load_critic(tiny_models["critic"]), "val_unseen")
    assert trained["reference_gap"] > 1e-3


def test_the_instruction_prior_never_reads_the_path_and_calibrates_the_critic_check(
        tiny_world: Path, tiny_models: dict, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    """A speaker trained with critic.blind gives one log p(X) whatever the path (views, actions or
    length); critic-check with it as --prior scores log R_intr minus log p(X) / |X|; each of the two
    kinds of speaker is refused where the other is expected, in one line naming the file."""
    from rcm_trainer.cli import main
    from rcm_trainer.context import Context
    from rcm_trainer.critic_check import critic_separation
    from rcm_trainer.critic_stage import pretrain_critic

    torch.manual_seed(0)
    blind = MatchingCritic(CriticConfig(9, 4, 8, 16, 8, 16, 16, 0.0, blind=True)).eval()
    tokens, lengths = torch.tensor([[4, 5, 6, EOS], [7, EOS, PAD, PAD]]), torch.tensor([4, 2])
    with torch.no_grad():
        one = blind.instruction_log_prob(torch.randn(2, 3, 36, 132), torch.randn(2, 3, 132), torch.tensor([3, 2]),
                                         tokens, lengths)
        other = blind.instruction_log_prob(torch.randn(2, 5, 36, 132), torch.randn(2, 5, 132), torch.tensor([5, 1]),
                                           tokens, lengths)
    torch.testing.assert_close(one, other)

    ctx = Context.create(small_config(tiny_world, tmp_path, "critic.blind=true", "critic.iterations=6"))
    prior, info = pretrain_critic(ctx)
    assert prior.cfg.blind and np.isfinite(info["val_seen_perplexity"])
    ctx.save(tmp_path / "prior.pt", "critic", prior)
    nav, critic = ctx.load_navigator(tiny_models["navigator"]), ctx.load_critic(tiny_models["critic"])
    check = critic_separation(ctx, nav, critic, "val_unseen", ctx.load_critic(tmp_path / "prior.pt", blind=True))
    assert np.isnan(check["auc_calibrated"]) or 0.0 <= check["auc_calibrated"] <= 1.0
    episodes = ctx.dataset.splits["val_unseen"]
    tok, lens = ctx.vocab.batch([e.instruction for e in episodes])
    b, d = len(episodes), prior.cfg.input_dim
    with torch.no_grad(), ctx.autocast():  # the check's precision (bf16 where the CPU has it)
        per_word = prior.instruction_log_prob(torch.zeros(b, 1, 36, d), torch.zeros(b, 1, d), torch.ones(b).long(),
                                              torch.from_numpy(tok), torch.from_numpy(lens)) / torch.from_numpy(lens)
    np.testing.assert_allclose(check["calibrated_scores"], np.log(check["scores"]) - per_word.float().numpy(),
                               atol=1e-5)
    assert "auc_calibrated" not in critic_separation(ctx, nav, critic, "val_unseen")

    with pytest.raises(ValueError, match="prior.pt: a path-blind instruction prior"):
        ctx.load_critic(tmp_path / "prior.pt")
    from rcm_critic_node.scorer import TrajectoryScorer
    with pytest.raises(CheckpointError, match="prior.pt: a path-blind instruction prior"):
        TrajectoryScorer(tmp_path / "prior.pt")  # the critic node refuses it as well
    common = ["--data", str(tiny_world), "--out", str(tmp_path), "--set", "common.progress=false"]
    nav_path, critic_path = str(tiny_models["navigator"]), str(tiny_models["critic"])
    for argv, named in ((["critic-check", "--checkpoint", nav_path, "--critic", critic_path, "--prior", critic_path],
                         "not an instruction prior"),
                        (["rl", "--init", nav_path, "--critic", str(tmp_path / "prior.pt"), "--save",
                          str(tmp_path / "r.pt")], "not a matching critic"),
                        (["pipeline", "--seeds", "0", "--results", str(tmp_path / "res"), "--set", "critic.blind=true"],
                         "critic.blind=true trains the instruction prior")):
        assert main(argv + common) == 1, argv
        err = capsys.readouterr().err.strip()
        assert err.count("\n") == 0 and named in err, (argv, err)
    assert not (tmp_path / "r.pt").exists()


def test_grounding_gain_is_zero_for_a_path_blind_critic_and_pairs_other_houses(tiny_world: Path, tiny_models: dict,
                                                                                tmp_path: Path) -> None:
    from rcm_trainer.context import Context
    from rcm_trainer.critic_check import grounding_gain, other_house_partner

    ctx = Context.create(small_config(tiny_world, tmp_path))
    episodes = ctx.dataset.splits["val_seen"]
    assert len({e.scan for e in episodes}) > 1
    for i in range(len(episodes)):
        assert episodes[other_house_partner(episodes, i)].scan != episodes[i].scan
    one_house = [e for e in episodes if e.scan == episodes[0].scan][:3]
    assert other_house_partner(one_house, 1) == 1
    blind = _blind_critic(ctx.load_critic(tiny_models["critic"]))
    none = grounding_gain(ctx, blind, "val_seen")
    assert none["tokens"] > 0 and abs(none["mean_gain"]) < 1e-6
    assert all(abs(g) < 1e-4 for _, g in none["largest"] + none["smallest"])
    trained = grounding_gain(ctx, ctx.load_critic(tiny_models["critic"]), "val_seen", top=3)
    assert abs(trained["mean_gain"]) > 1e-4 and len(trained["largest"]) == 3
    gains = [g for _, g in trained["largest"]]
    assert gains == sorted(gains, reverse=True) and trained["largest"][0][1] >= trained["smallest"][0][1]
    assert set(none["groups"]) == {"rooms", "objects", "directions"}
    assert all(g["tokens"] > 0 and abs(g["mean_gain"]) < 1e-6 for g in none["groups"].values())
    # a group's mean is its words' token-weighted mean: one word alone gives that word's mean
    word, gain = trained["largest"][0]
    one = grounding_gain(ctx, ctx.load_critic(tiny_models["critic"]), "val_seen",
                         groups={"one": frozenset({word}), "none": frozenset({"no-such-word"})})
    assert one["groups"]["one"]["mean_gain"] == pytest.approx(gain, abs=1e-4)
    assert one["groups"]["none"]["tokens"] == 0 and math.isnan(one["groups"]["none"]["mean_gain"])
    # against another path of the same house: pairs stay in the house, and a path-blind critic gains nothing
    from rcm_trainer.critic_check import same_house_partner
    for i, e in enumerate(episodes):
        j = same_house_partner(episodes, i)
        assert episodes[j].scan == e.scan and (episodes[j].path_id != e.path_id or j == i)
    assert same_house_partner(one_house[:1], 0) == 0
    within = grounding_gain(ctx, blind, "val_seen", partner="same_house")
    assert within["partner"] == "same_house" and within["tokens"] == none["tokens"] and abs(within["mean_gain"]) < 1e-6
    same = grounding_gain(ctx, ctx.load_critic(tiny_models["critic"]), "val_seen", partner="same_house")
    assert same["mean_gain"] != pytest.approx(trained["mean_gain"], abs=1e-6)
    with pytest.raises(ValueError, match="nearby"):
        grounding_gain(ctx, blind, "val_seen", partner="nearby")


def test_environmental_dropout_drops_the_same_image_channels_along_a_whole_path() -> None:
    from rcm_core.env_dropout import channel_masks, drop_environment

    d, p = 512, 0.4
    panoramas, actions = torch.rand(6, 5, 36, d + 128) + 0.1, torch.rand(6, 5, d + 128) + 0.1
    dp, da = drop_environment(panoramas, actions, d, p, np.random.default_rng(0))
    for x, dx in ((panoramas, dp), (actions, da)):
        assert torch.equal(dx[..., d:], x[..., d:])  # orientation untouched
        ratio = (dx[..., :d] / x[..., :d]).reshape(6, -1, d)
        # one mask per trajectory: every view and step of path b shares its row
        assert torch.allclose(ratio, ratio[:, :1].expand_as(ratio))
        assert torch.all((ratio.abs() < 1e-6) | ((ratio - 1 / (1 - p)).abs() < 1e-4))
    # the panoramas and the actions of one path share the mask; paths differ
    pm = (dp[:, 0, 0, :d] > 0)
    assert torch.equal(pm, da[:, 0, :d] > 0) and not torch.equal(pm[0], pm[1])
    keep = channel_masks(400, d, p, np.random.default_rng(1)) > 0
    assert abs(keep.float().mean().item() - (1 - p)) < 0.01
    same = drop_environment(panoramas, actions, d, 0.0, np.random.default_rng(0))
    assert same[0] is panoramas and same[1] is actions
    with pytest.raises(ValueError, match="environmental dropout"):
        channel_masks(1, d, 1.0, np.random.default_rng(0))
    with pytest.raises(ValueError, match="critic.env_dropout"):
        load_config(sets=["critic.env_dropout=1"])


def test_the_critic_stage_trains_on_environment_dropped_paths(tiny_world: Path, tmp_path: Path) -> None:
    from rcm_trainer.context import Context
    from rcm_trainer.critic_stage import pretrain_critic

    losses = {}
    for p in (0.0, 0.6):
        out = tmp_path / f"p{p}"
        ctx = Context.create(small_config(tiny_world, out, "critic.iterations=2", "common.eval_every=2",
                                          f"critic.env_dropout={p}"))
        pretrain_critic(ctx)
        records = [json.loads(line) for line in (out / "critic.log.jsonl").read_text().splitlines()]
        losses[p] = [r["loss"] for r in records if "loss" in r]
    assert len(losses[0.6]) == 2 and all(math.isfinite(v) for v in losses[0.6])
    # the same seed, batches and dropout stream: only the dropped channels change the first loss
    assert losses[0.6][0] != pytest.approx(losses[0.0][0], abs=1e-6)


def test_sil_selection_compares_the_critics_pick_with_greedy(tiny_world: Path, tiny_models: dict,
                                                             tmp_path: Path) -> None:
    from rcm_trainer.context import Context
    from rcm_trainer.critic_check import sil_selection

    ctx = Context.create(small_config(tiny_world, tmp_path))
    nav, critic = ctx.load_navigator(tiny_models["navigator"]), ctx.load_critic(tiny_models["critic"])
    sel = sil_selection(ctx, nav, critic, "val_unseen", samples=6)
    summary, _ = ctx.evaluate_navigator(nav, "val_unseen")
    assert sel["sr_greedy"] == pytest.approx(summary["success"])  # the policy's own greedy walk
    assert sel["episodes"] == len(ctx.dataset.splits["val_unseen"])
    assert sel["sr_oracle"] >= max(sel["sr_critic_pick"], sel["sr_sample"])  # any of the samples succeeds
    houses = sel["by_house"]  # per house, weighted by its episodes, the split's figures again
    assert set(houses) == {e.scan for e in ctx.dataset.splits["val_unseen"]}
    assert sum(h["episodes"] for h in houses.values()) == sel["episodes"]
    for key in ("sr_greedy", "sr_critic_pick", "sr_sample", "sr_oracle"):
        assert sum(h[key] * h["episodes"] for h in houses.values()) / sel["episodes"] == pytest.approx(sel[key]), key
    assert 0.0 <= sel["sr_critic_pick"] <= 1.0 and 0.0 <= sel["sr_sample"] <= 1.0
    mixed = sel["sr_pick_by_speaker_weight"]
    assert mixed["1.0"] == pytest.approx(sel["sr_critic_pick"])  # lambda 1 is the critic alone: SIL's pick
    assert all(0.0 <= sr <= sel["sr_oracle"] for sr in mixed.values())
    one = sil_selection(ctx, nav, critic, "val_unseen", samples=1)
    assert one["sr_critic_pick"] == one["sr_sample"] == one["sr_oracle"] and one["instructions_with_both"] == 0
    assert set(one["sr_pick_by_speaker_weight"].values()) == {one["sr_sample"]}
    # the rational listener: the greedy walk is one of at most samples + 1 distinct paths, ranked across episodes
    assert 1.0 <= sel["listener_candidates"] <= 7.0 and 1.0 <= one["listener_candidates"] <= 2.0
    assert np.isnan(sel["auc_listener"]) or 0.0 <= sel["auc_listener"] <= 1.0


def test_the_listener_posterior_counts_each_distinct_path_once() -> None:
    """log P(tau | X) among the candidate paths with a uniform prior, by hand; repeats of a path (the
    greedy walk sampled again, or one sample drawn twice) do not change it."""
    from rcm_trainer.critic_check import listener_log_posterior

    a, b, c = ("v0", "v1"), ("v0", "v2"), ("v0", "v3")
    assert listener_log_posterior(-5.0, a, []) == 0.0  # alone: certain
    assert listener_log_posterior(-5.0, a, [(-5.0, a)] * 9) == 0.0  # every sample walked the same path
    by_hand = -5.0 - math.log(math.exp(-5.0) + math.exp(-6.0) + math.exp(-4.0))
    assert listener_log_posterior(-5.0, a, [(-6.0, b), (-4.0, c), (-6.0, b), (-5.0, a)]) == pytest.approx(by_hand)
    # a walk the critic likes more than its alternatives gets the higher posterior, whatever the instruction's level
    assert listener_log_posterior(-50.0, a, [(-53.0, b)]) > listener_log_posterior(-5.0, a, [(-4.0, b)])


def test_sil_keeps_the_trajectory_the_reranking_puts_first() -> None:
    from rcm_core.rollout import Rollout
    from rcm_trainer.sil import picks

    # two instructions, three samples each: per trajectory R_intr, summed log pi and |X|
    r_intr = np.array([0.5, 0.2, 0.4, 0.1, 0.3, 0.6])
    steps_logp = [torch.tensor([-0.1, -1.0, -0.2, -0.1, -2.0, -0.5]), torch.tensor([-0.1, -1.0, -0.2, 0.0, -2.0, -0.5])]
    ro = Rollout(log_prob=steps_logp, active=[np.ones(6, bool), np.array([1, 1, 1, 0, 1, 1], bool)])
    words = np.array([4, 4, 4, 2, 2, 2])
    assert picks(words, ro, r_intr, 3, 1.0).tolist() == [0, 2]  # the best R_intr, as the paper keeps
    assert picks(words, ro, r_intr, 3, 0.0).tolist() == [0, 0]  # the most probable: -0.1 (one step) leads
    # lambda 0.5: 0.5 * 4 log R + 0.5 log pi -> [-1.49, -4.22, -2.03] and [-2.35, -3.20, -1.01]
    assert picks(words, ro, r_intr, 3, 0.5).tolist() == [0, 2]
    assert picks(words, ro, r_intr, 3, 0.9).tolist() == [0, 2]
    r_close = np.array([0.5, 0.52, 0.1, 0.3, 0.3, 0.3])  # the policy decides when the critic hardly does
    assert picks(words, ro, r_close, 3, 1.0).tolist() == [1, 0] and picks(words, ro, r_close, 3, 0.5).tolist() == [0, 0]


def test_candidate_words_score_each_candidate_against_every_word_wherever_it_stands(tiny_world: Path,
                                                                                    tmp_path: Path) -> None:
    from rcm_trainer.context import Context
    from rcm_trainer.supervised import train_supervised

    ctx = Context.create(small_config(tiny_world, tmp_path, "model.candidate_words=true", "supervised.iterations=3"))
    nav = ctx.new_navigator().eval()
    assert nav.cfg.candidate_words
    torch.manual_seed(0)
    cands = torch.randn(2, 3, 4, nav.cfg.input_dim)
    cands[:, :, 0] = 0  # STOP
    words = torch.randn(2, 7, nav.cfg.language_hidden)
    mask = torch.tensor([[True] * 7, [True] * 5 + [False] * 2])
    match = nav.candidate_word_match(cands, words, mask)
    assert match.shape == (2, 3, 4) and torch.all(match[:, :, 0] == 0)  # STOP matches nothing
    order = torch.tensor([4, 2, 0, 3, 1, 5, 6])  # shuffle the real words of both rows
    assert torch.allclose(nav.candidate_word_match(cands, words[:, order], mask), match, atol=1e-5)
    padded = words.clone()
    padded[1, 5:] = 100.0  # what stands past the end of a row is never read
    assert torch.allclose(nav.candidate_word_match(cands, padded, mask), match)
    train_supervised(ctx, nav.train(), "sl")
    ctx.save(tmp_path / "nav.pt", "navigator", nav)
    assert ctx.load_navigator(tmp_path / "nav.pt").cfg.candidate_words  # the switch travels in the checkpoint


def test_attention_strength_says_how_well_the_best_items_match() -> None:
    torch.manual_seed(0)
    att = Attention(4, 6, 5)
    query, context = torch.randn(2, 4), torch.randn(2, 3, 6)
    mask = torch.tensor([[True, True, True], [True, True, False]])
    with torch.no_grad():
        out, weights, match = att(query, context, mask, strength=True)
        plain = att(query, context, mask)
        scores = (att.w_q(query)[:, None] * att.w_x(context)).sum(2)
    assert torch.equal(out, plain[0]) and torch.equal(weights, plain[1])  # the same attention, one value more
    assert match[0] == pytest.approx(float(torch.logsumexp(scores[0], 0) - np.log(3)), abs=1e-5)
    assert match[1] == pytest.approx(float(torch.logsumexp(scores[1, :2], 0) - np.log(2)), abs=1e-5)
    with torch.no_grad():
        att.w_x.weight.zero_()  # every item scores the same: nothing stands out
        assert torch.allclose(att(query, context, mask, strength=True)[2], torch.zeros(2), atol=1e-6)


def test_landmark_gate_adds_the_weighed_textual_context_to_the_action_query(tiny_world: Path, tmp_path: Path) -> None:
    from rcm_trainer.context import Context
    from rcm_trainer.supervised import train_supervised

    ctx = Context.create(small_config(tiny_world, tmp_path, "model.landmark_gate=true", "supervised.iterations=3"))
    gated = ctx.new_navigator().eval()
    assert gated.gated and not ctx.new_navigator(cross_modal=False).gated  # seq2seq has no such attention
    plain = Navigator(replace(gated.cfg, landmark_gate=False)).eval()
    state = {k: v for k, v in gated.state_dict().items() if k != "w_c.weight"}
    width = plain.w_c.weight.shape[1]
    plain.load_state_dict({**state, "w_c.weight": gated.w_c.weight[:, :width]})
    torch.manual_seed(0)
    b, t, k, d = 2, 3, 4, gated.cfg.input_dim
    tokens, lengths = torch.randint(4, len(ctx.vocab), (b, 6)), torch.tensor([6, 4])
    args = (torch.randn(b, t, 36, d), torch.randn(b, t, k, d), torch.ones(b, t, k, dtype=torch.bool),
            torch.randn(b, t, d))
    with torch.no_grad():
        gated_logits, _ = gated.decide_sequence(gated.encode(tokens, lengths), *args)
        plain_logits, _ = plain.decide_sequence(plain.encode(tokens, lengths), *args)
        assert not torch.allclose(gated_logits, plain_logits, atol=1e-4)
        gated.w_c.weight[:, width:].zero_()  # without the gated block's weights it is the published query
        assert torch.allclose(gated.decide_sequence(gated.encode(tokens, lengths), *args)[0], plain_logits, atol=1e-5)
    train_supervised(ctx, gated.train(), "sl")
    ctx.save(tmp_path / "nav.pt", "navigator", gated)
    assert ctx.load_navigator(tmp_path / "nav.pt").cfg.landmark_gate  # the switch travels in the checkpoint


def test_the_language_table_marks_figures_that_older_summaries_lack() -> None:
    from rcm_trainer.report import language_table

    old = {"sr_own": 0.5, "sr_other_path": 0.2, "sr_no_vision": 0.3, "paths_one_trajectory": 0.4}
    new = {**old, "sr_own": 0.7, "sr_names_swapped": 0.6, "sr_turns_mirrored": 0.1}
    seeds = [{"language": {"RCM": {"val_seen": old, "val_unseen": old}}},
             {"language": {"RCM": {"val_seen": new, "val_unseen": new}}}]
    head, _, row = language_table(seeds).splitlines()
    cells = dict(zip([c.strip() for c in head.split("|")[1:-1]], [c.strip() for c in row.split("|")[1:-1]]))
    assert cells["val_seen SR own"].startswith("60.0") and cells["val_unseen SR names swapped"].startswith("60.0")
    assert cells["val_unseen SR turns mirrored"].startswith("10.0")
    only_old = language_table(seeds[:1]).splitlines()[2]
    assert only_old.count("| - ") == 4  # names swapped, turns mirrored, on both splits


def test_the_critic_row_gives_the_perplexity_of_the_split_the_seed_selected_on() -> None:
    from rcm_trainer.report import critic_perplexity_cell

    assert critic_perplexity_cell({"stages": {"critic": {"val_seen_perplexity": 3.19, "seconds": 9.0}}}) == "3.2"
    unseen = {"val_unseen_perplexity": 5.23, "val_unseen_near_miss_win": 0.9}
    assert critic_perplexity_cell({"stages": {"critic": unseen}}) == "5.2 (val_unseen)"
    assert critic_perplexity_cell({"stages": {}}) == "-"


def test_turn_dropout_removes_the_turn_words_of_a_share_of_the_episodes(tiny_world: Path, tmp_path: Path) -> None:
    from rcm_trainer.context import Context
    from rcm_trainer.supervised import drop_batch_turns, train_supervised
    from rcm_trainer.word_classes import TURN

    from rcm_trainer.config import load_config

    ctx = Context.create(small_config(tiny_world, tmp_path, "supervised.iterations=2", "supervised.turn_dropout=0.5"))
    eps = ctx.dataset.splits["train"]
    assert sum(bool(TURN.search(e.instruction)) for e in eps) > 0.8 * len(eps)
    batches_in = [eps[i:i + 8] for i in range(0, len(eps), 8)]
    rng = np.random.default_rng(0)
    none = [drop_batch_turns(b, 0.0, rng) for b in batches_in]
    rng = np.random.default_rng(0)
    every = [drop_batch_turns(b, 1.0, rng) for b in batches_in]
    rng = np.random.default_rng(0)
    half = [e for b in batches_in for e in drop_batch_turns(b, 0.5, rng)]
    assert none == batches_in
    assert not any(TURN.search(e.instruction) for b in every for e in b)
    assert [e.instr_id for b in every for e in b] == [e.instr_id for e in eps]  # same episodes, same order
    dropped = sum(a.instruction != e.instruction for a, e in zip(half, eps))
    assert 0.25 * len(eps) < dropped < 0.75 * len(eps)
    train_supervised(ctx, ctx.new_navigator(), "sl")  # the stage runs with it
    with pytest.raises(ValueError, match="supervised.turn_dropout"):
        load_config(sets=["supervised.turn_dropout=1.5"])


def test_turn_dropout_schedule_moves_from_start_to_end_over_the_stage(tiny_world: Path, tmp_path: Path,
                                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    import rcm_trainer.supervised as supervised
    from rcm_trainer.context import Context
    from rcm_trainer.word_classes import TURN

    from rcm_trainer.config import SupervisedConfig, load_config

    assert supervised.turn_dropout_at(SupervisedConfig(turn_dropout=0.5), 900) == 0.5  # no end: constant
    cfg = SupervisedConfig(iterations=5, turn_dropout=1.0, turn_dropout_end=0.5)
    assert [supervised.turn_dropout_at(cfg, i) for i in (0, 2, 4, 9)] == [1.0, 0.75, 0.5, 0.5]
    seen: list[list] = []
    original = supervised.sl_loss

    def recording(agent, ctx, batch, *args, **kwargs):
        seen.append(batch)
        return original(agent, ctx, batch, *args, **kwargs)

    monkeypatch.setattr(supervised, "sl_loss", recording)
    ctx = Context.create(small_config(tiny_world, tmp_path, "supervised.iterations=3", "supervised.turn_dropout=1",
                                      "supervised.turn_dropout_end=0", "common.batch_size=16"))
    supervised.train_supervised(ctx, ctx.new_navigator(), "sl")
    with_turns = [sum(bool(TURN.search(e.instruction)) for e in b) for b in seen]
    assert len(seen) == 3 and with_turns[0] == 0  # p = 1 at the first iteration: every turn word gone
    assert with_turns[-1] > 0.8 * len(seen[-1])
    plain = {e.instr_id: e.instruction for e in ctx.dataset.splits["train"]}
    assert all(e.instruction == plain[e.instr_id] for e in seen[-1])  # p = 0 at the last: none dropped
    with pytest.raises(ValueError, match="supervised.turn_dropout_end"):
        load_config(sets=["supervised.turn_dropout_end=1.5"])


def test_sil_rounds_keep_each_instructions_best_trajectory_of_any_round(tiny_world: Path, tiny_models: dict,
                                                                         tmp_path: Path) -> None:
    from rcm_trainer.context import Context
    from rcm_trainer.sil import BufferEntry, goal_free, merge, train_sil

    from rcm_trainer.config import load_config

    ep = goal_free(Context.create(small_config(tiny_world, tmp_path / "m")).dataset.splits["val_unseen"][0])
    a, b, c = BufferEntry(ep, (1, 0), 0.3), BufferEntry(ep, (2, 0), 0.5), BufferEntry(ep, (3, 0), 0.3)
    assert merge({"x": a}, {"x": b, "y": c}) == {"x": b, "y": c}
    assert merge({"x": b}, {"x": a}) == {"x": b} and merge({"x": a}, {"x": c}) == {"x": a}  # ties keep the earlier

    def run(rounds: int, out: Path):
        ctx = Context.create(small_config(tiny_world, out, "sil.iterations=4", "sil.samples=3", f"sil.rounds={rounds}",
                                          "sil.unseen_passes=0"))
        nav = ctx.load_navigator(tiny_models["navigator"])
        result, info = train_sil(ctx, nav, ctx.load_critic(tiny_models["critic"]), "sil", "val_unseen")
        logged = [json.loads(line) for line in (out / "sil.log.jsonl").read_text().splitlines()]
        return nav, result, info, [r for r in logged if "round" in r]

    nav1, one, info1, log1 = run(1, tmp_path / "one")
    nav3, three, info3, log3 = run(3, tmp_path / "three")
    assert one.iterations == 4 and three.iterations == 12 and info3["rounds"] == 3
    assert [r["round"] for r in log3] == [1, 2, 3]
    assert log3[0]["mean_best_r_intr"] == log1[0]["mean_best_r_intr"]  # round 1 is the single exploration
    best = [r["mean_best_r_intr"] for r in log3]
    assert best[0] <= best[1] <= best[2] and best[2] > best[0]  # later rounds only replace by a better R_intr
    assert sum(r["replaced"] for r in log3[1:]) > 0 and log3[0]["replaced"] == 0
    assert any(not torch.equal(p, q) for p, q in zip(nav1.state_dict().values(), nav3.state_dict().values()))
    with pytest.raises(ValueError, match="sil.rounds"):
        load_config(sets=["sil.rounds=0"])


def test_sil_unseen_explores_its_whole_split_and_imitates_it_for_a_number_of_passes(
        tiny_world: Path, tiny_models: dict, tmp_path: Path) -> None:
    from rcm_trainer.context import Context
    from rcm_trainer.progress import seed_progress
    from rcm_trainer.sil import train_sil

    from rcm_trainer.config import SILConfig, load_config

    default = SILConfig()
    # world v5's val_unseen (2376 instructions) and world v4's (324), batches of 64
    assert default.fit_iterations(True, 2376, 64) == 446
    assert default.fit_iterations(True, 324, 64) == 61
    assert default.fit_iterations(False, 2376, 64) == default.iterations  # SIL (train): its cap
    assert SILConfig(unseen_passes=0.0).fit_iterations(True, 2376, 64) == default.iterations
    assert default.fit_iterations(True, 20, 64) == 12  # a buffer smaller than a batch: one batch a pass
    # how many instructions each SIL explores: SIL (unseen) all of its split, SIL (train) its limit
    assert default.explored(True, 2376) == 2376 and default.explored(False, 2376) == default.explore_limit
    assert default.explored(False, 100) == 100
    assert SILConfig(unseen_explore_limit=96).explored(True, 2376) == 96

    def run(split: str, out: Path, *sets: str):
        cfg = small_config(tiny_world, out, "sil.iterations=3", "sil.samples=2", "sil.explore_limit=5", *sets)
        ctx = Context.create(cfg)
        result, info = train_sil(ctx, ctx.load_navigator(tiny_models["navigator"]),
                                 ctx.load_critic(tiny_models["critic"]), "sil_unseen_val", split)
        return ctx, result, info

    ctx, result, info = run("val_unseen", tmp_path / "u", "sil.unseen_passes=2")
    n = len(ctx.dataset.splits["val_unseen"])
    assert info["explored"] == n > 5  # explore_limit is SIL (train)'s
    assert info["iterations"] == result.iterations == round(2 * n / min(16, n))  # two passes of the buffer
    # `rcm_train progress` reads the cap from the exploration's record, not from sil.iterations
    phase = next(p for p in seed_progress(ctx.cfg, tmp_path / "u")["phases"] if p["name"] == "sil_unseen_val")
    assert phase["cap"] == info["iterations"] != 3
    _, limited, info = run("val_unseen", tmp_path / "l", "sil.unseen_passes=0", "sil.unseen_explore_limit=4")
    assert info["explored"] == 4 and limited.iterations == 3
    _, trained, info = run("train", tmp_path / "t", "sil.unseen_passes=2")
    assert info["explored"] == 5 and info["iterations"] == 3  # SIL (train): explore_limit, sil.iterations
    for bad in ("sil.unseen_passes=-1", "sil.unseen_explore_limit=-2"):
        with pytest.raises(ValueError, match=bad.split("=")[0]):
            load_config(sets=[bad])


def test_sampling_temperature_sharpens_towards_greedy_and_is_checked(tiny_world: Path, tiny_models: dict,
                                                                     tmp_path: Path) -> None:
    from rcm_trainer.context import Context

    from rcm_trainer.config import load_config

    ctx = Context.create(small_config(tiny_world, tmp_path))
    agent = ctx.agent(ctx.load_navigator(tiny_models["navigator"]))
    agent.policy.eval()
    eps = ctx.dataset.splits["val_unseen"]
    with torch.no_grad():
        greedy = agent.rollout(ctx.env, eps, "greedy").action_sequences()
        cold = agent.rollout(ctx.env, eps, "sample", generator=torch.Generator().manual_seed(0),
                             temperature=1e-4).action_sequences()
        warm = agent.rollout(ctx.env, eps, "sample", generator=torch.Generator().manual_seed(0)).action_sequences()
    assert cold == greedy and warm != greedy
    with pytest.raises(ValueError, match="temperature"):
        agent.rollout(ctx.env, eps, "sample", temperature=0.0)
    for bad, key in (("sil.temperature=0", "sil.temperature"), ("sil.speaker_weight=1.5", "sil.speaker_weight")):
        with pytest.raises(ValueError, match=key):
            load_config(sets=[bad])


def test_an_unknown_split_is_one_line_naming_it_before_anything_runs(tiny_world: Path, tiny_models: dict,
                                                                      tmp_path: Path,
                                                                      capsys: pytest.CaptureFixture) -> None:
    from rcm_trainer.cli import main

    nav, critic = str(tiny_models["navigator"]), str(tiny_models["critic"])
    common = ["--data", str(tiny_world), "--out", str(tmp_path), "--set", "common.progress=false"]
    commands = [["evaluate", "--checkpoint", nav, "--split", "nope"],
                ["language", "--checkpoint", nav, "--splits", "val_seen", "nope"],
                ["reading", "--checkpoint", nav, "--split", "nope"],
                ["critic-check", "--checkpoint", nav, "--critic", critic, "--split", "nope"],
                ["sil", "--init", nav, "--critic", critic, "--split", "nope", "--save", str(tmp_path / "s.pt")],
                ["supervised", "--save", str(tmp_path / "x.pt"), "--set", "common.select_split=nope"],
                ["critic", "--save", str(tmp_path / "c.pt"), "--set", "common.curve_splits=val_seen,nope"]]
    for argv in commands:
        assert main(argv + common) == 1, argv
        err = capsys.readouterr().err.strip()
        assert err.count("\n") == 0 and "'nope'" in err and "val_unseen" in err, (argv, err)
    assert not (tmp_path / "x.pt").exists() and not (tmp_path / "s.pt").exists()


def test_each_stage_passes_its_own_weight_decay_to_adam(tiny_world: Path, tiny_models: dict, tmp_path: Path,
                                                         monkeypatch: pytest.MonkeyPatch) -> None:
    """critic, supervised, rl and sil each build Adam with the weight decay of their own config section."""
    from rcm_trainer.context import Context
    from rcm_trainer.critic_stage import pretrain_critic
    from rcm_trainer.reinforce import train_rl
    from rcm_trainer.sil import train_sil
    from rcm_trainer.supervised import train_supervised

    seen: list[float] = []
    build = Context.optimizer

    def record(self, model, lr, weight_decay=0.0):
        seen.append(weight_decay)
        opt = build(self, model, lr, weight_decay)
        assert opt.param_groups[0]["weight_decay"] == weight_decay
        return opt

    monkeypatch.setattr(Context, "optimizer", record)
    ctx = Context.create(small_config(tiny_world, tmp_path, "critic.iterations=1", "critic.weight_decay=0.1",
                                      "supervised.iterations=1", "supervised.weight_decay=0.2",
                                      "rl.iterations=1", "rl.weight_decay=0.3", "sil.iterations=1",
                                      "sil.weight_decay=0.4", "sil.explore_limit=4", "sil.samples=2"))
    critic, _ = pretrain_critic(ctx)
    nav = ctx.load_navigator(tiny_models["navigator"])
    train_supervised(ctx, nav, "sl_wd")
    train_rl(ctx, nav, critic, "rl_wd")
    train_sil(ctx, nav, critic, "sil_wd", "train")
    assert seen == [0.1, 0.2, 0.3, 0.4]


def test_the_anneal_goes_on_from_the_best_checkpoint_at_a_lower_lr(tiny_world: Path, tmp_path: Path,
                                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    """supervised.anneal_iterations: a second phase from the first phase's best, at lr * anneal_factor,
    logged as <stage>_anneal; the best of both is kept."""
    from rcm_trainer.context import Context
    from rcm_trainer.supervised import train_supervised

    lrs: list[float] = []
    build = Context.optimizer

    def record(self, model, lr, weight_decay=0.0):
        lrs.append(lr)
        return build(self, model, lr, weight_decay)

    monkeypatch.setattr(Context, "optimizer", record)
    ctx = Context.create(small_config(tiny_world, tmp_path, "supervised.iterations=4", "common.eval_every=2",
                                      "supervised.patience=100", "supervised.lr=1e-3",
                                      "supervised.anneal_iterations=4", "supervised.anneal_factor=0.25"))
    res = train_supervised(ctx, ctx.new_navigator(), "sl")
    assert lrs == [1e-3, 2.5e-4]

    def evals(name: str) -> dict[int, float]:
        recs = [json.loads(line) for line in (tmp_path / f"{name}.log.jsonl").read_text().splitlines()]
        return {r["iteration"]: r["val_spl"] for r in recs if "val_spl" in r}

    main, tail = evals("sl"), evals("sl_anneal")
    assert sorted(main) == [0, 2, 4] and sorted(tail) == [0, 2, 4]
    assert tail[0] == pytest.approx(max(main.values()))  # it starts from the first phase's best weights
    assert res.best_score == pytest.approx(max(tail.values())) and res.iterations == 8
    ctx.cfg.supervised.anneal_factor = 0.0
    with pytest.raises(ValueError, match="anneal_factor 0.0"):
        train_supervised(ctx, ctx.new_navigator(), "sl_bad")


def test_the_anneal_on_original_fine_tunes_without_the_augmentation(tiny_world: Path, tmp_path: Path,
                                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    """supervised.anneal_on_original: phase one trains on train + augmented episodes, the anneal on the
    train split alone (Speaker-Follower's fine-tuning); switched off, the anneal keeps the mix."""
    from dataclasses import replace

    from rcm_trainer.context import Context

    from rcm_trainer import supervised

    seen: list[tuple[bool, set[str]]] = []  # (in the anneal phase?, instruction ids of the batch)
    loss = supervised.sl_loss

    def record(agent, ctx, batch, *args, **kwargs):
        seen.append((anneal[0], {e.instr_id for e in batch}))
        return loss(agent, ctx, batch, *args, **kwargs)

    fit = supervised.fit
    anneal = [False]

    def fit_phase(ctx, name, *args, **kwargs):
        anneal[0] = name.endswith("_anneal")
        return fit(ctx, name, *args, **kwargs)

    monkeypatch.setattr(supervised, "sl_loss", record)
    monkeypatch.setattr(supervised, "fit", fit_phase)
    ctx = Context.create(small_config(tiny_world, tmp_path, "supervised.iterations=6", "common.eval_every=3",
                                      "supervised.patience=100", "supervised.anneal_iterations=6",
                                      "supervised.anneal_factor=1", "supervised.anneal_on_original=true",
                                      "common.batch_size=8"))
    train = {e.instr_id for e in ctx.dataset.splits["train"]}
    extra = [replace(e, instr_id=f"aug{k}_0", path_id=-1 - k) for k, e in enumerate(ctx.dataset.splits["train"])]
    supervised.train_supervised(ctx, ctx.new_navigator(), "sl", extra)
    first = set().union(*(ids for a, ids in seen if not a))
    second = set().union(*(ids for a, ids in seen if a))
    assert len([a for a, _ in seen if a]) == 6 and len([a for a, _ in seen if not a]) == 6
    assert any(i.startswith("aug") for i in first)  # phase one mixes in the augmentation
    assert second and second <= train  # the anneal sees the original split only
    seen.clear()
    ctx.cfg.supervised.anneal_on_original = False
    supervised.train_supervised(ctx, ctx.new_navigator(), "sl_mixed", extra)
    assert any(i.startswith("aug") for a, ids in seen if a for i in ids)  # off: the anneal keeps the mix


def test_weight_average_by_hand_and_the_swap_restores_the_trained_weights() -> None:
    from rcm_trainer.context import WeightAverage

    model = torch.nn.Linear(1, 1, bias=False)
    model.register_buffer("steps", torch.tensor(0))
    with torch.no_grad():
        model.weight.fill_(1.0)
    avg = WeightAverage(model, 0.5)
    with torch.no_grad():
        model.weight.fill_(3.0)
        model.steps.fill_(7)
    avg.update(model)  # decay ramps: min(0.5, 2 / 11)
    d = 2 / 11
    assert avg.state()["weight"].item() == pytest.approx(d * 1.0 + (1 - d) * 3.0)
    assert avg.state()["steps"].item() == 7  # integer buffers are copied, not averaged
    for _ in range(20):
        avg.update(model)
    assert avg.state()["weight"].item() == pytest.approx(3.0, abs=1e-5)
    with torch.no_grad():
        model.weight.fill_(5.0)
    avg.update(model)  # now the full decay 0.5 applies
    assert avg.state()["weight"].item() == pytest.approx(0.5 * 3.0 + 0.5 * 5.0, abs=1e-4)
    with avg.swapped_in(model):
        assert model.weight.item() == pytest.approx(4.0, abs=1e-4)
    assert model.weight.item() == 5.0
    with pytest.raises(ValueError, match="ema_decay must lie in"):
        WeightAverage(model, 1.0)


def test_with_ema_the_fit_scores_keeps_and_resumes_the_averaged_weights(tiny_world: Path, tmp_path: Path) -> None:
    from rcm_trainer.context import Context, fit

    ctx = Context.create(small_config(tiny_world, tmp_path, "common.eval_every=2", "common.ema_decay=0.6"))
    torch.manual_seed(0)
    model = torch.nn.Linear(3, 1)
    x = torch.randn(16, 3)
    seen: list[torch.Tensor] = []

    def score() -> dict:
        seen.append(model.weight.detach().clone())
        return {"spl": -float(model.weight.detach().abs().sum())}  # any score; the test checks which weights it saw

    step = lambda _: (((model(x) - 1.0) ** 2).mean(), {})  # noqa: E731
    fit(ctx, "avg", model, 0.1, 4, 100, step, score, "spl")
    state = torch.load(tmp_path / "avg.state.pt", weights_only=True)
    assert torch.equal(seen[-1], state["average"]["weight"])  # evaluations see the average...
    assert not torch.allclose(state["average"]["weight"], state["model"]["weight"])  # ...not the trained weights
    best = max(range(len(seen)), key=lambda i: -float(seen[i].abs().sum()))
    assert torch.equal(model.weight, seen[best])  # and the kept best is an averaged state
    res = fit(ctx, "avg", model, 0.1, 6, 100, step, score, "spl")  # resumes at 4 with the saved average
    assert res.iterations == 6 and len(seen) == 3 + 1
    resumed = torch.load(tmp_path / "avg.state.pt", weights_only=True)["average"]["weight"]
    assert torch.equal(seen[-1], resumed)
    ctx.cfg.common.ema_decay = 0.0
    fit(ctx, "plain", model, 0.1, 2, 100, step, score, "spl")
    ctx.cfg.common.ema_decay = 0.6
    with pytest.raises(ValueError, match="plain.state.pt: saved without common.ema_decay"):
        fit(ctx, "plain", model, 0.1, 4, 100, step, score, "spl")


def test_export_halves_a_checkpoint_that_loads_back_as_the_same_model(tiny_world: Path, tiny_models: dict,
                                                                    tmp_path: Path) -> None:
    """`rcm_train export`: the shipped assets' form, float16 weights that load into a float32 module whose
    weights match the original's to half precision; a missing checkpoint exits 1."""
    from rcm_core.dataset import R2RDataset
    from rcm_trainer.cli import main

    out = tmp_path / "navigator_fp16.pt"
    assert main(["export", "--checkpoint", str(tiny_models["navigator"]), "--kind", "navigator",
                 "--out", str(out)]) == 0
    blob = torch.load(out, weights_only=True)
    assert blob["extra"]["dtype"] == "float16"
    assert all(v.dtype == torch.float16 for v in blob["state_dict"].values() if v.is_floating_point())
    dim = R2RDataset(tiny_world, ("val_unseen",)).feature_dim
    full, _, _ = load_model(tiny_models["navigator"], "navigator", Navigator, NavigatorConfig, dim)
    half, _, _ = load_model(out, "navigator", Navigator, NavigatorConfig, dim)
    for (name, a), b in zip(full.state_dict().items(), half.state_dict().values()):
        assert b.dtype == a.dtype and torch.allclose(a, b, atol=1e-2, rtol=1e-3), name
    assert main(["export", "--checkpoint", str(tmp_path / "none.pt"), "--kind", "navigator", "--out", str(out)]) == 1
