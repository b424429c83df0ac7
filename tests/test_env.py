"""The batched panoramic environment: candidates, orientation features, headings, teacher, limits."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from conftest import hand_feature, vid
from rcm_core.conventions import STOP
from rcm_core.dataset import R2RDataset
from rcm_core.env import BatchObservation, PanoramicEnv
from rcm_core.geometry import closest_view, orientation_feature, view_orientation


@pytest.fixture
def env(hand_dir: Path) -> PanoramicEnv:
    return PanoramicEnv(R2RDataset(hand_dir, ("val_seen",)), max_steps=4)


def test_view_conventions() -> None:
    assert closest_view(0.0, 0.0) == 12  # straight ahead at the horizon
    assert closest_view(math.radians(90), math.radians(-30)) == 3  # right, looking down
    assert closest_view(math.radians(330), math.radians(25)) == 35
    f = orientation_feature(np.array(math.pi / 2), np.array(0.0))
    assert f.shape == (128,)
    np.testing.assert_allclose(f[:4], [1.0, 0.0, 0.0, 1.0], atol=1e-7)
    np.testing.assert_allclose(f[4:8], f[:4])
    vo = view_orientation(math.radians(30))
    np.testing.assert_allclose(vo[13, :4], [0.0, 1.0, 0.0, 1.0], atol=1e-6)  # view 13 faces the agent's heading


def test_candidates_stop_first_and_features(env: PanoramicEnv) -> None:
    eps = env.dataset.splits["val_seen"]
    obs = env.reset(eps[:1])
    # At A (0,0) heading 0 (+y): the only neighbour is B at (2,0), i.e. heading 90 deg, view 12 + 3 = 15.
    assert obs.cand_mask.tolist() == [[True, True]]
    assert obs.cand_viewpoint == [[vid("B")]]
    assert not obs.cand_feat[0, STOP].any()  # STOP: all-zero feature
    np.testing.assert_allclose(obs.cand_feat[0, 1, :4], np.array(hand_feature("A"), np.float32).reshape(36, 4)[15])
    np.testing.assert_allclose(obs.cand_feat[0, 1, 4:8], [1.0, 0.0, 0.0, 1.0], atol=1e-6)  # 90 deg to the right
    assert obs.teacher.tolist() == [1] and obs.distance[0] == pytest.approx(6.0)
    assert obs.panorama.shape == (1, 36, 4) and obs.view_orient.shape == (1, 36, 128)


def test_moving_faces_the_candidate_and_teacher_reaches_goal(env: PanoramicEnv) -> None:
    eps = env.dataset.splits["val_seen"]
    obs = env.reset(eps[:2], headings=[0.0, math.pi])
    obs = env.step([1, 1])
    assert obs.heading == pytest.approx([math.pi / 2] * 2)
    # At B: neighbours A (heading 270) and C (heading 90) in graph order; relative to heading 90 deg
    assert obs.cand_viewpoint[0] == [vid("A"), vid("C")]
    np.testing.assert_allclose(obs.cand_feat[0, 1, 4:6], [0.0, -1.0], atol=1e-6)  # A is behind
    np.testing.assert_allclose(obs.cand_feat[0, 2, 4:6], [0.0, 1.0], atol=1e-6)  # C ahead
    while not env.all_done:
        obs = env.step(obs.teacher)
    traj = [t[0] for t in env.results()[0]["trajectory"]]
    assert traj == [vid(n) for n in "ABCD"]
    assert obs.distance.tolist() == [0.0, 0.0]


def test_step_limit_and_finished_episodes_ignore_actions(env: PanoramicEnv) -> None:
    eps = env.dataset.splits["val_seen"]
    obs = env.reset(eps[:2])
    obs = env.step([1, STOP])
    assert obs.done.tolist() == [False, True]
    for _ in range(3):  # A-B-A-B-A: bouncing, limit 4 actions
        back = obs.cand_viewpoint[0].index(vid("A")) + 1 if vid("A") in obs.cand_viewpoint[0] else 1
        obs = env.step([back, 1])
    assert obs.done.tolist() == [True, True]
    res = env.results()
    assert len(res[0]["trajectory"]) == 5 and len(res[1]["trajectory"]) == 1


def test_invalid_action_is_rejected(env: PanoramicEnv) -> None:
    env.reset(env.dataset.splits["val_seen"][:1])
    with pytest.raises(ValueError, match="out of range 0..1"):
        env.step([2])
    with pytest.raises(ValueError, match="got 2 actions for a batch of 1"):
        env.step([0, 0])


def test_free_mode_start_override(env: PanoramicEnv) -> None:
    obs = env.reset(env.dataset.splits["val_seen"][:1], starts=[vid("C")], headings=[0.0])
    assert obs.viewpoint == [vid("C")] and sorted(obs.cand_viewpoint[0]) == sorted([vid("B"), vid("D")])
    with pytest.raises(ValueError, match="not an included viewpoint"):
        env.reset(env.dataset.splits["val_seen"][:1], starts=["0" * 32])


def test_tiny_world_oracle_succeeds_everywhere(tiny_world: Path) -> None:
    from rcm_core.metrics import evaluate, parse_results
    from rcm_world.baselines import run_oracle
    ds = R2RDataset(tiny_world, ("train", "val_unseen"))
    env = PanoramicEnv(ds)
    for split in ("train", "val_unseen"):
        summary, _ = evaluate(parse_results(None, run_oracle(env, ds.splits[split])), ds, split)
        assert summary["success"] == 1.0 and summary["spl"] == pytest.approx(1.0)
        assert summary["ndtw"] == pytest.approx(1.0)
    scan = ds.splits["train"][0].scan
    assert env.candidates(scan, 0) is env.candidates(scan, 0)  # computed once per (scan, viewpoint)


def test_random_walker_takes_five_real_edges(tiny_world: Path) -> None:
    from rcm_world.baselines import RANDOM_STEPS, run_random_walker
    ds = R2RDataset(tiny_world, ("val_unseen",))
    env = PanoramicEnv(ds)
    eps = ds.splits["val_unseen"]
    runs = [run_random_walker(env, eps, np.random.default_rng(s)) for s in (0, 0, 1)]
    assert runs[0] == runs[1] and runs[0] != runs[2]  # random, and repeatable in the seed
    for ep, res in zip(eps, runs[0]):
        g = ds.graph(ep.scan)
        traj = [g.index[v] for v, _, _ in res["trajectory"]]
        assert len(traj) == RANDOM_STEPS + 1 and traj[0] == g.index[ep.start]
        assert all(g.is_edge(a, b) for a, b in zip(traj, traj[1:]))


def test_forward_candidate_follows_the_r2r_forward_action() -> None:
    from rcm_world.baselines import forward_candidate
    heads = np.array([0.0, math.pi / 2, math.pi])
    assert forward_candidate(heads, 0.1) == 1  # nearest the view centre
    assert forward_candidate(heads, math.pi - 0.4) == 3
    # 45 deg: nothing within +-30 deg, so turn right (clockwise) 30 deg: pi/2 is then 15 deg off
    assert forward_candidate(heads, math.pi / 4) == 2
    # -45 deg: turning right brings 0 into view first, not pi
    assert forward_candidate(heads, -math.pi / 4) == 1
    assert forward_candidate(np.array([]), 0.0) == STOP


def test_random_heading_walks_forward_and_baselines_cli(tiny_world: Path, tmp_path: Path) -> None:
    import json

    from rcm_world.baselines import forward_candidate, main, run_random_heading
    ds = R2RDataset(tiny_world, ("val_unseen",))
    env = PanoramicEnv(ds)
    eps = ds.splits["val_unseen"]
    results = run_random_heading(env, eps, np.random.default_rng(0))
    starts = [res["trajectory"][0][1] for res in results]
    assert len(set(starts)) == len(eps) and starts != [ep.heading for ep in eps]  # its own random headings
    for ep, res in zip(eps, results):
        g = ds.graph(ep.scan)
        traj = res["trajectory"]
        nodes = [g.index[v] for v, _, _ in traj]
        assert len(nodes) == 6
        for (_, before, _), a, b in zip(traj[:-1], nodes[:-1], nodes[1:]):
            cands = env.candidates(ep.scan, a)
            assert cands.nodes[forward_candidate(cands.heading, before) - 1] == b  # R2R's forward, every step
    assert main(["--data", str(tiny_world), "--splits", "val_unseen", "--out", str(tmp_path)]) == 0
    table = json.loads((tmp_path / "baselines.json").read_text())["val_unseen"]
    assert set(table) == {"random walker", "random heading (R2R protocol)", "shortest-path oracle"}
    assert table["shortest-path oracle"]["success"] == 1.0
    assert table["random walker"]["success"] < 1.0 and table["random walker"]["episodes"] == len(eps)


def test_single_observation_builds_what_the_environment_builds(tiny_world: Path) -> None:
    """The navigator node's one-agent observation and the environment's batch go through the same
    candidate stacking and view orientation, so the navigator sees identical inputs."""
    env = PanoramicEnv(R2RDataset(tiny_world, ("val_unseen",)))
    eps = env.dataset.splits["val_unseen"][:3]
    obs = env.reset(eps)
    for _ in range(3):
        for i in range(len(eps)):
            n = int(obs.cand_mask[i].sum()) - 1
            one = BatchObservation.single(obs.panorama[i], float(obs.heading[i]), float(obs.elevation[i]),
                                          list(obs.cand_feat[i, 1:n + 1]), obs.cand_viewpoint[i], obs.viewpoint[i])
            np.testing.assert_array_equal(one.cand_feat[0], obs.cand_feat[i, :n + 1])
            assert one.cand_mask[0].all() and one.cand_mask.shape == (1, n + 1)
            np.testing.assert_array_equal(one.view_orient[0], obs.view_orient[i])
            np.testing.assert_array_equal(one.panorama[0], obs.panorama[i])
        obs = env.step(np.where(obs.cand_mask.sum(1) > 1, 1, STOP))
    empty = BatchObservation.single(obs.panorama[0], 0.0, 0.0, [], [])
    assert empty.cand_feat.shape == (1, 1, obs.cand_feat.shape[2]) and not empty.cand_feat.any()


def test_simulator_names_stale_and_future_moves(tiny_world: Path) -> None:
    from rcm_interfaces_py.messages import MoveCommand
    from rcm_sim_node.simulator import MoveRejected, Simulator

    sim = Simulator(R2RDataset(tiny_world, ("val_unseen",)), "val_unseen")
    obs = sim.start_next()
    first = next(i for i, c in enumerate(obs.candidates, 1) if c)  # any neighbour
    obs = sim.apply(MoveCommand(obs.episode, 0, first))
    with pytest.raises(MoveRejected, match="stale move for step 0 of episode 1, which is at step 1"):
        sim.apply(MoveCommand(obs.episode, 0, 0))
    with pytest.raises(MoveRejected, match="future move for step 3 of episode 1, which is at step 1"):
        sim.apply(MoveCommand(obs.episode, 3, 0))


def test_episode_orders(tiny_world: Path) -> None:
    from rcm_sim_node.simulator import Simulator, ordered_episodes

    ds = R2RDataset(tiny_world, ("train",))
    eps = ds.splits["train"]
    assert ordered_episodes(eps, "sequential") == eps
    shuffled = ordered_episodes(eps, "shuffled")
    assert sorted(e.instr_id for e in shuffled) == sorted(e.instr_id for e in eps) and shuffled != eps
    assert ordered_episodes(eps, "shuffled") == shuffled  # seeded: the demo serves the same episodes each run
    # a house's paths are listed together, so the first episodes in split order are one house's
    assert len({e.scan for e in eps[:6]}) == 1 and len({e.scan for e in shuffled[:6]}) > 1
    assert Simulator(ds, "train", order="shuffled", num_episodes=6).queue == shuffled[:6]
    with pytest.raises(ValueError, match="episode_order 'random' is not one of sequential, shuffled"):
        ordered_episodes(eps, "random")
