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
from rcm_interfaces_py.messages import REFUSE, REFUSE_UNKNOWN_WORDS, EpisodeStart
from rcm_navigator_node.decider import WAIT_CRITIC, WAIT_EPISODE, BeamPlanner, Decider, Decision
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


def _walk(sim: Simulator, decider: Decider, scorer: TrajectoryScorer | None) -> tuple[list[str], list[str]]:
    """Walk one beam-mode episode; returns the viewpoints and the notices the decisions carried."""
    obs = sim.start_next()
    assert decider.announce(sim.announcement()).move is None
    first = decider.decide(obs)
    assert first.move is None and first.waiting == WAIT_CRITIC and first.scoring is not None  # waits for the critic
    again = decider.decide(obs)  # a re-sent first observation does not search again
    assert again.move is None and again.scoring is first.scoring
    speaker = None
    if scorer is not None:
        speaker = np.array(scorer.score_batch(first.scoring.items())[1])
    decision = decider.complete_plan(first.scoring, speaker)
    assert decision.info and "hypotheses" in decision.info
    notices = []
    while (obs := sim.apply(decision.move)) is not None:
        decision = decider.decide(obs)
        notices += [decision.notice] if decision.notice else []
    return sim.viewpoints(), notices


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
        walked, notices = _walk(sim, decider, scorer)
        assert walked == want["chosen_path"], ep.instr_id
        # the row's honest path walks every expanded viewpoint too: never shorter than the chosen path
        assert len(want["trajectory"]) >= len(walked)
        assert notices == []


def test_beam_mode_follows_its_plan_and_falls_back_to_greedy_when_the_map_is_wrong(tiny_world: Path,
                                                                                     tiny_models: dict) -> None:
    sim = Simulator(R2RDataset(tiny_world, ("val_unseen",)), "val_unseen")
    decider = Decider(tiny_models["navigator"], "beam", planner=BeamPlanner(tiny_world, "val_unseen"))
    obs = sim.start_next()
    decider.announce(sim.announcement())
    request = decider.decide(obs).scoring
    with pytest.raises(ValueError, match="critic scores for"):
        decider.complete_plan(request, np.zeros(len(request.items()) + 1))  # scores for other hypotheses
    assert decider.is_current(request)  # still waiting
    assert decider.complete_plan(request, None).move is not None  # no critic: the follower's own ranking
    assert not decider.is_current(request)
    assert decider.complete_plan(request, None) == Decision()  # answered once only
    target = obs.candidates[-1].viewpoint
    ep = decider.episode

    def again(plan: list[str]) -> Decision:
        ep.step, ep.last_move, ep.plan = 0, None, plan
        return decider.decide(obs)

    planned = again([obs.viewpoint, target])
    assert planned.move.action == len(obs.candidates) and planned.notice is None  # the planned neighbour
    assert again([obs.viewpoint]).move.action == 0  # the plan ends here: STOP
    # the world differs from the map: the planned neighbour is missing from the observation
    obs.candidates = obs.candidates[:-1]
    fallback = again([obs.viewpoint, target])
    assert 0 <= fallback.move.action <= len(obs.candidates)
    assert fallback.notice and "does not match the beam map" in fallback.notice
    assert ep.plan == []  # greedy from here on


def test_a_refused_instruction_ends_its_episode_with_the_reason_the_move_carries(tiny_world: Path,
                                                                                tiny_models: dict) -> None:
    """The navigator's status line and the simulator's result travel on different topics, so the REFUSE
    move's code carries the reason into the result."""
    sim = Simulator(R2RDataset(tiny_world, ("val_unseen",)), "val_unseen")
    decider = Decider(tiny_models["navigator"])
    known = next(w for w in decider.vocab.words if w.isalpha() and len(w) > 2)
    cases = [("向左转，走进厨房。", REFUSE, "it has no words the tokenizer reads"),
             (f"zyzzyva quux blorf {known}", REFUSE_UNKNOWN_WORDS, "too few of its words are in the navigator's"),
             (f"{known} {known} zyzzyva", None, None)]
    for text, code, why in cases:
        obs = sim.start_free(text)
        notice = decider.announce(sim.announcement()).notice or ""
        decision = decider.decide(obs)
        if code is None:  # two of three words known: followed, the unknown one named
            assert decision.move.action >= 0 and "'zyzzyva'" in notice
            sim.finish("superseded")
            continue
        assert decision.move.action == code and notice.startswith(f"refusing episode {obs.episode} ")
        assert sim.apply(decision.move) is None and sim.end_status() == "refused"
        res = sim.finish("refused", sim.refusal_reason())
        assert res.status == "refused" and why in res.reason and res.metrics["steps"] == 0.0


def test_a_new_episode_supersedes_a_pending_search(tiny_world: Path, tiny_models: dict) -> None:
    sim = Simulator(R2RDataset(tiny_world, ("val_unseen",)), "val_unseen")
    decider = Decider(tiny_models["navigator"], "beam", planner=BeamPlanner(tiny_world, "val_unseen"))
    obs = sim.start_next()
    decider.announce(sim.announcement())
    request = decider.decide(obs).scoring
    other = EpisodeStart(obs.episode + 1, "free9", obs.scan, obs.viewpoint, "walk to the kitchen and stop", 10, True)
    assert decider.announce(other).waiting is None
    assert not decider.is_current(request)
    assert decider.complete_plan(request, None) == Decision()  # a late answer for the old search is dropped
    assert decider.decide(obs).waiting == WAIT_EPISODE  # the old episode is no longer the announced one


def test_beam_mode_needs_a_map_and_a_matching_one(tiny_world: Path, tiny_models: dict, hand_dir: Path) -> None:
    with pytest.raises(ValueError, match="needs a map"):
        Decider(tiny_models["navigator"], "beam")
    with pytest.raises(ValueError, match="beam_size"):
        BeamPlanner(tiny_world, "val_unseen", cfg=BeamConfig(beam_size=0))
    with pytest.raises(ValueError, match="dimension"):
        Decider(tiny_models["navigator"], "beam", planner=BeamPlanner(hand_dir, "val_seen"))


def test_greedy_decider_waits_for_its_announcement_and_walks_the_rollouts_path(tiny_world: Path,
                                                                              tiny_models: dict) -> None:
    """The decider (node core) and the trainer's greedy rollout build the navigator's inputs with the
    same function, so one episode decided observation by observation takes the rollout's actions."""
    from rcm_core.env import PanoramicEnv
    from rcm_core.rollout import NavigatorAgent

    dataset = R2RDataset(tiny_world, ("val_unseen",))
    sim = Simulator(dataset, "val_unseen")
    decider = Decider(tiny_models["navigator"])
    agent = NavigatorAgent(decider.model, decider.vocab)
    for ep in dataset.splits["val_unseen"][:4]:
        obs = sim.start_next()
        early = decider.decide(obs)  # the observation overtakes its episode's announcement
        assert early.move is None and early.waiting == WAIT_EPISODE
        decision = decider.announce(sim.announcement())  # answers the held observation
        moves = []
        while decision.move is not None:
            moves.append(decision.move.action)
            obs = sim.apply(decision.move)
            if obs is None:
                break
            decision = decider.decide(obs)
        with torch.no_grad():
            want = agent.rollout(PanoramicEnv(dataset), [ep], "greedy").action_sequences()[0]
        assert moves == want, ep.instr_id
