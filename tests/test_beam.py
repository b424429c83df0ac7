"""Critic-reranked beam search outside ROS: the critic's batched scoring, the navigator's beam mode
(walks exactly the path the trainer's "+ beam search" row chooses), and its fallback when the world
does not match the map."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import small_config
from rcm_core.beam_search import BeamConfig
from rcm_core.dataset import R2RDataset
from rcm_critic_node.scorer import TrajectoryScorer
from rcm_navigator_node.decider import BeamPlanner, Decider
from rcm_sim_node.simulator import Simulator


def test_score_batch_equals_intrinsic_reward_per_trajectory(tiny_models: dict) -> None:
    scorer = TrajectoryScorer(tiny_models["critic"])
    f = scorer.feature_dim + 128
    rng = np.random.default_rng(0)
    items = [(rng.standard_normal((t, 36, f)).astype(np.float32), rng.standard_normal((t, f)).astype(np.float32), text)
             for t, text in ((3, "walk to the kitchen"), (5, "turn left and stop by the sofa"), (1, "stop"))]
    scores, log_probs, tokens = scorer.score_batch(items)
    for (p, a, text), s, lp, n in zip(items, scores, log_probs, tokens):
        tok, ln = scorer.vocab.batch([text])
        alone = scorer.model.intrinsic_reward(torch.from_numpy(p)[None], torch.from_numpy(a)[None],
                                              torch.tensor([len(a)]), torch.from_numpy(tok), torch.from_numpy(ln))
        assert s == pytest.approx(float(alone[0].detach()), rel=1e-5)  # padding in the batch changes nothing
        assert 0.0 < s <= 1.0 and n == len(text.split()) + 1  # the words and <EOS>
        assert lp == pytest.approx(n * math.log(s), rel=1e-5)


def _walk(sim: Simulator, decider: Decider, scorer: TrajectoryScorer | None) -> list[str]:
    instruction, obs = sim.start_next()
    decider.set_instruction(instruction)
    assert decider.decide(obs) is None and decider.pending is not None  # waits for the critic
    assert decider.decide(obs) is None  # a re-sent first observation does not search again
    speaker = None
    if scorer is not None:
        speaker = np.array(scorer.score_batch(decider.scoring_request())[1])
    move = decider.complete_plan(speaker)
    while (obs := sim.apply(move)) is not None:
        move = decider.decide(obs)
    return sim.viewpoints()


def test_beam_mode_walks_the_path_the_trainer_chooses(tiny_world: Path, tiny_models: dict, tmp_path: Path) -> None:
    from rcm_trainer.beam_eval import beam_search
    from rcm_trainer.context import Context

    ctx = Context.create(small_config(tiny_world, tmp_path))
    eps = ctx.dataset.splits["val_unseen"][:8]
    offline = beam_search(ctx, ctx.load_navigator(tiny_models["navigator"]), ctx.load_critic(tiny_models["critic"]),
                          eps)
    sim = Simulator(R2RDataset(tiny_world, ("val_unseen",)), "val_unseen")
    decider = Decider(tiny_models["navigator"], "beam", planner=BeamPlanner(tiny_world, "val_unseen"))
    scorer = TrajectoryScorer(tiny_models["critic"])
    for ep, want in zip(eps, offline):
        walked = _walk(sim, decider, scorer)
        assert walked == want["chosen_path"], ep.instr_id
        # the row's honest path walks every expanded viewpoint too: never shorter than the chosen path
        assert len(want["trajectory"]) >= len(walked)
        assert decider.notice is None


def test_beam_mode_follows_its_plan_and_falls_back_to_greedy_when_the_map_is_wrong(tiny_world: Path,
                                                                                     tiny_models: dict) -> None:
    sim = Simulator(R2RDataset(tiny_world, ("val_unseen",)), "val_unseen")
    decider = Decider(tiny_models["navigator"], "beam", planner=BeamPlanner(tiny_world, "val_unseen"))
    instruction, obs = sim.start_next()
    decider.set_instruction(instruction)
    assert decider.decide(obs) is None
    with pytest.raises(ValueError, match="critic scores for"):
        decider.complete_plan(np.zeros(len(decider.scoring_request()) + 1))  # scores for other hypotheses
    assert decider.pending is not None  # still waiting
    decider.complete_plan(None)  # no critic: the follower's own ranking
    target = obs.candidates[-1].viewpoint
    ep = decider.episode

    def again(plan: list[str]):
        ep.step, ep.last_move, ep.plan = 0, None, plan
        return decider.decide(obs)

    assert again([obs.viewpoint, target]).action == len(obs.candidates)  # the planned neighbour
    assert again([obs.viewpoint]).action == 0  # the plan ends here: STOP
    assert decider.notice is None
    # the world differs from the map: the planned neighbour is missing from the observation
    obs.candidates = obs.candidates[:-1]
    move = again([obs.viewpoint, target])
    assert 0 <= move.action <= len(obs.candidates)
    assert decider.notice and "does not match the beam map" in decider.notice
    assert ep.plan == []  # greedy from here on


def test_beam_mode_needs_a_map_and_a_matching_one(tiny_world: Path, tiny_models: dict, hand_dir: Path) -> None:
    with pytest.raises(ValueError, match="needs a map"):
        Decider(tiny_models["navigator"], "beam")
    with pytest.raises(ValueError, match="beam_size"):
        BeamPlanner(tiny_world, "val_unseen", cfg=BeamConfig(beam_size=0))
    with pytest.raises(ValueError, match="dimension"):
        Decider(tiny_models["navigator"], "beam", planner=BeamPlanner(hand_dir, "val_seen"))
