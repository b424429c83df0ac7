"""The language-use check tells a walker that ignores the words from one that follows them.

Scripted walkers on the tiny world: one that ignores the instruction (five moves to the first
candidate, then STOP) must score the same with another path's instruction as with its own, and give one
trajectory per path; one that follows the instruction (it walks to the goal of the path the instruction
was written for) must succeed with its own and mostly fail with another path's. Two that read one class
of words each (the turns, or the names of rooms and objects) must lose nothing when the other class is
changed and lose when theirs is."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from rcm_core.dataset import Episode, R2RDataset
from rcm_core.env import PanoramicEnv
from rcm_trainer.language_use import (
    language_use,
    mirrored_turns,
    one_trajectory_share,
    other_path_instructions,
    swapped_names,
    without_vision,
)
from rcm_trainer.word_classes import LEFT_RIGHT, NAME, NAME_KINDS, without_turns


@pytest.fixture(scope="module")
def dataset(tiny_world: Path) -> R2RDataset:
    return R2RDataset(tiny_world, ("train", "val_seen", "val_unseen", "test"))


def language_blind(env: PanoramicEnv, episodes: list[Episode]) -> list[dict]:
    obs = env.reset(episodes)
    for _ in range(5):
        obs = env.step(np.where(obs.cand_mask.sum(1) > 1, 1, 0))
    env.step(np.zeros(len(episodes), np.int64))
    return env.results()


def follower(dataset: R2RDataset, key=lambda text: text):
    """Walks to the goal of the first episode of the same house whose instruction has the same `key`
    (the whole text by default); stops at the start for an instruction it has never seen."""
    goal_of: dict = {}
    for split in dataset.splits.values():
        for e in split:
            goal_of.setdefault((e.scan, key(e.instruction)), e.goal)

    def walk(env: PanoramicEnv, episodes: list[Episode]) -> list[dict]:
        # where the instruction leads: the goal of the path it describes, from this episode's start
        targets = [Episode(e.instr_id, e.path_id, e.scan, (e.start, goal_of.get((e.scan, key(e.instruction)), e.start)),
                           e.heading, e.instruction) for e in episodes]
        obs = env.reset(targets)
        while not env.all_done:
            obs = env.step(np.where(obs.done, 0, obs.teacher))
        return env.results()
    return walk


@pytest.mark.parametrize("split", ["val_seen", "val_unseen"])
def test_a_walker_that_ignores_the_words_scores_the_same_with_any_instruction(dataset: R2RDataset,
                                                                               split: str) -> None:
    figures = language_use(language_blind, dataset, split)
    assert figures["sr_own"] == figures["sr_other_path"]
    assert figures["paths_one_trajectory"] == 1.0
    assert figures["sr_no_vision"] == figures["sr_own"]  # it never looks either
    assert figures["sr_names_swapped"] == figures["sr_turns_mirrored"] == figures["sr_own"]


@pytest.mark.parametrize("split", ["val_seen", "val_unseen"])
def test_a_walker_that_follows_the_words_needs_its_own_instruction(dataset: R2RDataset, split: str) -> None:
    figures = language_use(follower(dataset), dataset, split)
    assert figures["sr_own"] == 1.0
    assert figures["sr_other_path"] <= 0.5, figures
    assert figures["sr_no_vision"] == 1.0
    assert figures["sr_names_swapped"] <= 0.5 and figures["sr_turns_mirrored"] < 1.0, figures
    # the three instructions of a path lead to the same goal, hence one trajectory per path
    assert figures["paths_one_trajectory"] == 1.0


def turns_heard(text: str) -> tuple[str, ...]:
    return tuple(w.lower() for w in LEFT_RIGHT.findall(text))


def names_heard(text: str) -> tuple[str, ...]:
    return tuple(w.lower() for w in NAME.findall(text))


@pytest.mark.parametrize("split", ["val_seen", "val_unseen"])
def test_swapped_names_and_mirrored_turns_tell_which_words_a_walker_reads(dataset: R2RDataset, split: str) -> None:
    turns = language_use(follower(dataset, turns_heard), dataset, split)
    names = language_use(follower(dataset, names_heard), dataset, split)
    assert turns["sr_names_swapped"] == turns["sr_own"] > turns["sr_turns_mirrored"], turns
    assert names["sr_turns_mirrored"] == names["sr_own"] > names["sr_names_swapped"], names


def test_names_are_swapped_for_other_things_of_their_kind_and_nothing_else_changes(dataset: R2RDataset) -> None:
    eps = dataset.splits["train"] + dataset.splits["val_unseen"]
    swapped = swapped_names(eps, np.random.default_rng(0))
    assert swapped == swapped_names(eps, np.random.default_rng(0))  # seeded
    changed = 0
    for e, s in zip(eps, swapped):
        assert (s.instr_id, s.path, s.heading) == (e.instr_id, e.path, e.heading)
        before, after = NAME.findall(e.instruction), NAME.findall(s.instruction)
        assert len(before) == len(after) and NAME.sub("#", e.instruction) == NAME.sub("#", s.instruction)
        for a, b in zip(before, after):
            meant, now = NAME_KINDS[a.lower()], NAME_KINDS[b.lower()]
            assert not meant & now, (a, b)  # never another name of the same room type or category
            assert max(meant)[0] in {k for k, _ in now}  # a room for a room, an object for an object
        changed += bool(before)
    assert changed > 0.9 * len(eps)  # nearly every instruction names a room or an object


def test_mirrored_turns_exchange_left_and_right_only() -> None:
    e = Episode("1_0", "1", "s", ("a", "b"), 0.0, "Turn left, then Right at the sofa. Go straight; left again.")
    (m,) = mirrored_turns([e])
    assert m.instruction == "Turn right, then Left at the sofa. Go straight; right again."
    assert mirrored_turns([m])[0].instruction == e.instruction


def test_other_path_instructions_come_from_the_same_house_and_another_path(dataset: R2RDataset) -> None:
    eps = dataset.splits["val_unseen"]
    swapped = other_path_instructions(eps, np.random.default_rng(0))
    by_text = {e.instruction: e for split in dataset.splits.values() for e in split}
    for e, s in zip(eps, swapped):
        source = by_text[s.instruction]
        assert (s.instr_id, s.path, s.heading) == (e.instr_id, e.path, e.heading)
        assert source.scan == e.scan and source.path_id != e.path_id


def test_no_vision_zeroes_only_the_features(dataset: R2RDataset) -> None:
    blind = without_vision(dataset)
    assert not blind.features.any() and dataset.features.any()
    assert blind.splits is dataset.splits and blind.graphs is dataset.graphs


def test_one_trajectory_share_by_hand() -> None:
    same = [[["a", 0, 0], ["b", 0, 0]]] * 2
    results = [{"instr_id": "1_0", "trajectory": same[0]}, {"instr_id": "1_1", "trajectory": same[1]},
               {"instr_id": "2_0", "trajectory": [["a", 0, 0]]}, {"instr_id": "2_1", "trajectory": [["c", 0, 0]]}]
    assert one_trajectory_share(results) == 0.5


def test_cli_language_check_prints_the_figures(tiny_world: Path, tiny_models: dict, tmp_path: Path,
                                               capsys: pytest.CaptureFixture) -> None:
    import json

    from rcm_trainer.cli import main

    assert main(["language", "--checkpoint", str(tiny_models["navigator"]), "--data", str(tiny_world),
                 "--out", str(tmp_path), "--set", "common.progress=false", "--splits", "val_unseen"]) == 0
    out = capsys.readouterr().out
    figures = json.loads(out.strip().splitlines()[-1])["val_unseen"]
    assert "another path's instruction" in out and figures["episodes"] > 0


def test_without_turns_removes_the_turn_words_only() -> None:
    text = "Turn left at the sofa, go straight, then turn around."
    assert without_turns(text) == "Turn at the sofa, go , then turn ."
    assert without_turns("Walk into the kitchen.") == "Walk into the kitchen."
