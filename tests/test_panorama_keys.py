"""The shortcuts of rollouts without gradients: the panorama-key cache (rcm_core.panorama_keys) decides
what the uncached rollout decides, computes each state's keys once, stays within its bound, and
refuses where it would be wrong (training mode, teacher forcing, feature masks); a batch's repeated
instructions are encoded once; SIL's exploration keeps the same buffer with both."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import small_config
from rcm_core.panorama_keys import PanoramaKeyCache
from rcm_core.rollout import NavigatorAgent


def _agent(tiny_world: Path, tmp_path: Path, cross_modal: bool = True):
    from rcm_trainer.context import Context

    ctx = Context.create(small_config(tiny_world, tmp_path, "common.precision=fp32"))
    torch.manual_seed(0)
    nav = ctx.new_navigator(cross_modal).eval()
    return ctx, NavigatorAgent(nav, ctx.vocab, precision="fp32")


def _states(results: list[dict]) -> set:
    """The (viewpoint, heading, elevation) states the walks decided at."""
    return {tuple(step) for r in results for step in r["trajectory"]}


@pytest.mark.parametrize("cross_modal", [True, False])
def test_cached_keys_decide_as_the_uncached_rollout(tiny_world: Path, tmp_path: Path, cross_modal: bool) -> None:
    ctx, agent = _agent(tiny_world, tmp_path, cross_modal)
    eps = ctx.dataset.splits["val_unseen"]
    with torch.no_grad():
        plain = agent.rollout(ctx.env, eps, "greedy")
        cache = PanoramaKeyCache(agent.policy)
        cached = agent.rollout(ctx.env, eps, "greedy", key_cache=cache)
        again = agent.rollout(ctx.env, eps, "greedy", key_cache=cache)  # every state a hit
    for ro in (cached, again):
        assert ro.results == plain.results
        for a, b in zip(plain.log_prob, ro.log_prob):
            torch.testing.assert_close(a, b, rtol=1e-6, atol=1e-6)
    # one computation per state met (each a state of some walk); the instructions of a path share their start
    assert cache.computed == len(cache) <= len(_states(plain.results))
    assert 2 * cache.computed < cache.lookups
    assert (cache.visual is None) == (not cross_modal)


def test_rollout_all_caches_over_its_chunks(tiny_world: Path, tmp_path: Path) -> None:
    ctx, agent = _agent(tiny_world, tmp_path)
    eps = ctx.dataset.splits["val_seen"]
    with torch.no_grad():
        plain = agent.rollout_all(ctx.env, eps, chunk=5, cache_keys=False)
        assert agent.rollout_all(ctx.env, eps, chunk=5) == plain
        sampled = [agent.rollout_all(ctx.env, eps, "sample", generator=torch.Generator().manual_seed(3), chunk=5,
                                     cache_keys=flag) for flag in (False, True)]
        teacher = agent.rollout_all(ctx.env, eps, "teacher", chunk=5)  # decided all at once: no cache
    assert sampled[0] == sampled[1]
    assert [r["trajectory"][-1][0] for r in teacher] == [e.path[-1] for e in eps]


def test_a_small_bound_starts_over_and_changes_nothing(tiny_world: Path, tmp_path: Path) -> None:
    ctx, agent = _agent(tiny_world, tmp_path)
    eps = ctx.dataset.splits["val_unseen"]
    with torch.no_grad():
        plain = agent.rollout(ctx.env, eps, "greedy")
        cache = PanoramaKeyCache(agent.policy, max_states=len(eps))
        bounded = agent.rollout(ctx.env, eps, "greedy", key_cache=cache)
    assert bounded.results == plain.results
    assert len(cache) <= len(eps)
    assert cache.computed > len(cache)  # it started over at least once


def test_the_cache_refuses_where_its_keys_would_be_wrong(tiny_world: Path, tmp_path: Path) -> None:
    ctx, agent = _agent(tiny_world, tmp_path)
    eps = ctx.dataset.splits["val_unseen"][:4]
    cache = PanoramaKeyCache(agent.policy)
    with torch.no_grad():
        with pytest.raises(ValueError, match="key cache"):
            agent.rollout(ctx.env, eps, "teacher", key_cache=cache)
        masks = torch.ones(len(eps), ctx.dataset.feature_dim)
        with pytest.raises(ValueError, match="key cache"):
            agent.rollout(ctx.env, eps, "greedy", feature_masks=masks, key_cache=cache)
        agent.policy.train()
        with pytest.raises(ValueError, match="key cache"):
            agent.rollout(ctx.env, eps, "greedy", key_cache=cache)
        with pytest.raises(ValueError, match="evaluation mode"):
            PanoramaKeyCache(agent.policy)
        obs = ctx.env.reset(eps)
        pano = torch.zeros(len(eps), 1, 36, agent.policy.cfg.input_dim)
        keys = cache.keys(obs.table, obs.rows, obs.heading, obs.elevation, pano[:, 0])
        with pytest.raises(ValueError, match="evaluation mode"):
            agent.policy.walk_sequence(pano, pano[:, :, 0], keys=type(keys)(*(k[:, None] for k in keys)))


def test_training_evaluation_runs_without_gradients_only(tiny_world: Path, tmp_path: Path) -> None:
    """With gradients on, rollout_all builds no cache (training rollouts keep the plain path)."""
    ctx, agent = _agent(tiny_world, tmp_path)
    eps = ctx.dataset.splits["val_seen"][:6]
    seen = []
    original = PanoramaKeyCache.keys

    def spy(self, *args):
        seen.append(len(args[0]))
        return original(self, *args)

    PanoramaKeyCache.keys = spy
    try:
        agent.rollout_all(ctx.env, eps)
        assert not seen
        with torch.no_grad():
            agent.rollout_all(ctx.env, eps)
    finally:
        PanoramaKeyCache.keys = original
    assert sum(seen) >= len(eps) and np.all(np.array(seen) > 0)


def test_repeated_instructions_are_encoded_once_without_gradients(tiny_world: Path, tmp_path: Path) -> None:
    ctx, agent = _agent(tiny_world, tmp_path)
    texts = [e.instruction for e in ctx.dataset.splits["val_unseen"][:5]]
    repeated = [t for t in texts for _ in range(4)]
    rows = []
    encode = agent.policy.encode

    def spy(tokens, lengths):
        rows.append(len(tokens))
        return encode(tokens, lengths)

    agent.policy.encode = spy
    with torch.no_grad():
        once = agent.encode(repeated)
    with torch.enable_grad():
        plain = agent.encode(repeated)  # with gradients every row is encoded (their backward differs)
    assert rows == [len(set(texts)), len(repeated)]
    for a, b in zip(once, plain):
        torch.testing.assert_close(a, b.detach(), rtol=1e-6, atol=1e-6)


def test_sil_exploration_keeps_its_buffer_with_the_shortcuts(tiny_world: Path, tmp_path: Path,
                                                             monkeypatch: pytest.MonkeyPatch) -> None:
    """SIL's exploration (ten samples of each instruction) with the key cache and the instructions
    encoded once picks the trajectories it picks without them."""
    import rcm_trainer.sil as sil

    ctx, agent = _agent(tiny_world, tmp_path)
    critic = ctx.new_critic().eval()
    eps = ctx.dataset.splits["val_unseen"][:12]
    fast = sil.explore(ctx, agent.policy, critic, eps, 10, seed=3)

    def plain_encode(self, instructions):
        tokens, lengths = self.vocab.batch(instructions)
        return self.policy.encode(torch.from_numpy(tokens), torch.from_numpy(lengths))

    monkeypatch.setattr(sil, "PanoramaKeyCache", lambda model: None)
    monkeypatch.setattr(NavigatorAgent, "encode", plain_encode)
    assert sil.explore(ctx, agent.policy.eval(), critic, eps, 10, seed=3) == fast
    assert len(fast) == len(eps)


def test_one_cache_over_walks_in_two_feature_tables(tiny_world: Path, tmp_path: Path) -> None:
    """A cache carried from walk to walk (the language check's) starts over when the feature table
    changes (the zeroed-vision walk), so no state is given another table's keys."""
    from rcm_core.env import PanoramicEnv
    from rcm_trainer.language_use import language_use, navigator_walker, without_vision

    ctx, agent = _agent(tiny_world, tmp_path)
    eps = ctx.dataset.splits["val_unseen"]
    blind = PanoramicEnv(without_vision(ctx.dataset))
    cache = PanoramaKeyCache(agent.policy)
    with torch.no_grad():
        for env in (ctx.env, blind, ctx.env):
            assert agent.rollout_all(env, eps, key_cache=cache) == agent.rollout_all(env, eps, cache_keys=False)
    assert cache.table is ctx.dataset.features
    shared = language_use(navigator_walker(ctx, agent.policy), ctx.dataset, "val_unseen")

    def uncached(env, episodes):
        with torch.no_grad():
            return agent.rollout_all(env, episodes, cache_keys=False)

    assert shared == language_use(uncached, ctx.dataset, "val_unseen")
