"""The procedural world: determinism, R2R-like statistics, splits, features and instructions."""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from conftest import shared_dir
from rcm_core.dataset import R2RDataset
from rcm_world.generate import PRESETS, generate
from rcm_world.instructions import path_events, write_instructions
from rcm_world.layout import build_house
from rcm_world.render import SEMANTIC_DIM, FeatureEncoder, RenderConfig, semantic_panorama


@pytest.fixture(scope="module")
def default_world(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    """The default preset's houses, paths and instructions (features at D = 16 to keep it quick), and its
    statistics as `stats.json` holds them."""
    preset = replace(PRESETS["default"], render=replace(PRESETS["default"].render, feature_dim=16))
    out = shared_dir(tmp_path_factory, "default16", lambda d: generate(d, preset, seed=0, verbose=False))
    return out, json.loads((out / "stats.json").read_text())


def _digest(folder: Path) -> str:
    h = hashlib.sha256()
    for p in sorted(folder.rglob("*")):
        if p.is_file() and p.name != "stats.json":
            h.update(p.name.encode() + p.read_bytes())
    return h.hexdigest()


def test_generation_is_deterministic_in_the_seed(tmp_path: Path, tiny_world: Path) -> None:
    generate(tmp_path / "a", PRESETS["tiny"], seed=0, verbose=False)
    generate(tmp_path / "b", PRESETS["tiny"], seed=1, verbose=False)
    assert _digest(tmp_path / "a") == _digest(tiny_world)
    assert _digest(tmp_path / "b") != _digest(tiny_world)


def test_default_world_statistics_are_r2r_like(default_world: tuple[Path, dict]) -> None:
    _, s = default_world
    lo, hi = s["viewpoints_per_house_range"]
    assert 40 <= lo and hi <= 120
    assert 3.0 <= s["mean_degree"] <= 5.0
    assert 1.5 <= s["edge_length_m"] <= 2.5
    assert s["region_types"] >= 15 and s["object_categories"] >= 40
    assert s["two_floor_houses"] >= 3 and s["regions"]["stairs"] == s["two_floor_houses"]
    assert s["excluded_viewpoints"] >= s["houses"]
    assert 4 <= s["path_edges"] <= 7 and 5 <= s["path_length_m"] <= 20
    assert 20 <= s["words_per_instruction"] <= 35
    assert s["vocab_all"] >= 600
    assert 0.9 <= s["paths"]["val_unseen"] / 783 <= 1.1  # R2R's val_unseen: 783 paths (world v5)
    probe, standardised = s["appearance_probe"], s["appearance_probe_standardised"]
    assert standardised["unseen_viewpoints"] == probe["unseen_viewpoints"] > 0
    assert 0 <= standardised["unseen_pct"] <= 100


def test_only_the_instruction_tells_the_plausible_paths_apart(default_world: tuple[Path, dict]) -> None:
    """Many plausible paths per start; a listener given the instruction finds the right one far above chance,
    and given another path's instruction it does not."""
    g = default_world[1]["instruction_grounding"]
    assert g["instructions"] == sum(default_world[1]["instructions"].values())
    assert g["alternatives_per_start_median"] >= 10 and g["alternatives_per_start_min"] >= 2
    assert g["top1_pct"] > 4 * g["chance_top1_pct"]
    assert g["control_top1_pct"] < 2 * g["chance_top1_pct"]
    assert g["goal_within_3m_pct"] > g["chance_within_3m_pct"] + 30
    assert g["control_within_3m_pct"] < g["chance_within_3m_pct"] + 10
    # the turns alone take the listener a little above chance; the names carry most of the path
    assert g["chance_within_3m_pct"] < g["turns_only_goal_within_3m_pct"] < g["names_only_goal_within_3m_pct"] - 20
    assert g["names_only_top1_pct"] > 2 * g["turns_only_top1_pct"]


def test_path_words_are_what_the_walker_perceives() -> None:
    from rcm_world.grounding import PathDescriber, tokens

    from rcm_world import lexicon as lx
    house = build_house("h", np.random.default_rng(3))
    nb = house.neighbors()
    start = next(v.idx for v in house.viewpoints if v.included and v.door < 0 and len(nb[v.idx]) >= 2)
    first = nb[start][0]
    dx, dy = (house.viewpoints[first].position - house.viewpoints[start].position)[:2]
    heading = math.atan2(dx, dy)
    describer = PathDescriber(house)
    region = house.rooms[house.viewpoints[start].room].region
    straight = describer.words([start, first], heading)
    assert set(tokens(lx.REGIONS[region][0])) - {"room", "area"} <= straight
    assert "left" not in straight and "right" not in straight
    assert "left" in describer.words([start, first], heading + math.pi / 2)  # the move is 90 deg to the left
    assert "right" in describer.words([start, first], heading - math.pi / 2)


def test_the_listener_masks_count_as_the_word_sets_do() -> None:
    """The listener's bit masks (its speed) give the Jaccard of the word sets, and tokens are the
    same for ASCII and other text."""
    from rcm_world.grounding import GROUNDED, _jaccard, mask, tokens

    assert tokens("Turn LEFT, then go up-stairs; don't stop.") == ["turn", "left", "then", "go", "up-stairs",
                                                                   "don't", "stop"]
    assert tokens("Walk past the café, turn left") == ["walk", "past", "the", "café", "turn", "left"]
    rng = np.random.default_rng(0)
    vocab = sorted(GROUNDED) + ["walk", "the"]  # two words the listener does not hear
    for _ in range(200):
        a, b = ({w for w in vocab if rng.random() < q} for q in rng.uniform(0, 0.2, 2))
        a_, b_ = a & GROUNDED, b & GROUNDED
        want = len(a_ & b_) / len(a_ | b_) if a_ or b_ else 0.0
        assert _jaccard(mask(a), mask(b)) == want


def test_splits_paths_and_houses(default_world: tuple[Path, dict]) -> None:
    root, _ = default_world
    ds = R2RDataset(root, ("train", "val_seen", "val_unseen", "test"), load_features=False)
    data = {s: json.loads((root / f"R2R_{s}.json").read_text()) for s in ds.splits}
    scans = {s: {r["scan"] for r in d} for s, d in data.items()}
    assert scans["val_seen"] <= scans["train"]
    assert not scans["train"] & scans["val_unseen"] and not scans["train"] & scans["test"]
    assert not scans["val_unseen"] & scans["test"]
    train_pairs = {(r["path"][0], r["path"][-1]) for r in data["train"]}
    assert not train_pairs & {(r["path"][0], r["path"][-1]) for r in data["val_seen"]}
    for recs in data.values():
        for r in recs:
            g = ds.graph(r["scan"])
            a, b = g.index[r["path"][0]], g.index[r["path"][-1]]
            assert 4 <= len(r["path"]) - 1 <= 7 and 5.0 <= r["distance"] <= 20.0
            assert g.distances[a, b] == pytest.approx(r["distance"], abs=1e-3)
            assert len(g.shortest_path(a, b)) == len(r["path"])  # a shortest path
            assert len(r["instructions"]) == 3 and len(set(r["instructions"])) >= 2
            assert 0 <= r["heading"] < 2 * math.pi


def test_connectivity_files_have_excluded_entries_and_symmetric_edges(tiny_world: Path) -> None:
    scan = (tiny_world / "connectivity" / "scans.txt").read_text().split()[0]
    data = json.loads((tiny_world / "connectivity" / f"{scan}_connectivity.json").read_text())
    assert any(not e["included"] for e in data)
    assert all(len(e["image_id"]) == 32 and len(e["pose"]) == 16 for e in data)
    for i, e in enumerate(data):
        for j, u in enumerate(e["unobstructed"]):
            assert u == data[j]["unobstructed"][i]


def test_instructions_follow_the_path() -> None:
    house = build_house("h", np.random.default_rng(3))
    rng = np.random.default_rng(0)
    nb = house.neighbors()
    start = next(v.idx for v in house.viewpoints if v.included and v.door < 0 and len(nb[v.idx]) >= 2)
    first = nb[start][0]
    # face the first move exactly, then make it the first move of two different paths
    dx, dy = (house.viewpoints[first].position - house.viewpoints[start].position)[:2]
    heading = math.atan2(dx, dy)
    events = path_events(house, [start, first], heading)
    assert events[0].kind == "start_turn" and events[0].detail == "straight"
    events = path_events(house, [start, first], heading + math.pi / 2)  # the move is then 90 deg to the left
    assert events[0].detail == "left"
    assert events[-1].kind == "stop"
    texts = write_instructions(house, [start, first], heading + math.pi / 2, rng)
    assert len(set(texts)) == 3
    assert sum("left" in t.lower() or "u-turn" in t.lower() for t in texts) >= 2


def test_orderings_vary_and_each_room_keeps_one_name(default_world: tuple[Path, dict]) -> None:
    import re

    from rcm_core.graph import NavGraph
    from rcm_world.generate import PathLimits, connectivity_records, sample_paths
    from rcm_world.instructions import Writer

    from rcm_world import lexicon as lx
    texts = [t for r in json.loads((default_world[0] / "R2R_train.json").read_text()) for t in r["instructions"]]
    lead = r"(^|[.,] |and (then )?)(at|when you reach|once you reach|after|when you get to|once you are in|" \
           r"when you get into|as soon as you enter|after entering|inside|with|in) [^,.]+, "
    fronted = sum(bool(re.search(lead, t, re.IGNORECASE)) for t in texts) / len(texts)
    assert 0.15 < fronted < 0.85  # both orders are common
    # one name per room within an instruction: paths whose rooms all have different region types
    rng = np.random.default_rng(5)
    object_names = sorted({n for c in lx.CATEGORIES for n in c.synonyms}, key=len, reverse=True)
    checked = 0
    for seed in range(6):
        house = build_house("h", np.random.default_rng(seed))
        graph = NavGraph.from_records("h", connectivity_records(house))
        to_house = [v.idx for v in house.viewpoints if v.included]
        for path, _ in sample_paths(graph, rng, 20, PathLimits(), set()):
            hp = [to_house[i] for i in path]
            rooms = {r for i in hp for r in house.vp_rooms(house.viewpoints[i])}
            regions = [house.rooms[r].region for r in rooms]
            if len(set(regions)) != len(regions):
                continue
            events = path_events(house, hp, 0.0)
            for _ in range(5):
                text = " " + Writer(house, rng).write(events).lower().replace(".", " ").replace(",", " ") + " "
                for obj in object_names:  # "office chair" names a chair, not the office
                    text = text.replace(f" {obj} ", " _ ")
                for region in set(regions) - {"stairs"}:  # "take the stairs" names the flight, not the room
                    names = {n for n in lx.REGIONS[region] if f" {n} " in text}
                    longest = {n for n in names if not any(n != m and n in m for m in names)}
                    assert len(longest) <= 1, (region, longest, text)
                checked += 1
    assert checked >= 50


def test_stairs_are_described() -> None:
    for seed in range(40):
        house = build_house("h", np.random.default_rng(seed))
        if house.floors == 2:
            break
    stair = [v.idx for v in house.viewpoints if v.stair]
    base = next(v.idx for v in house.viewpoints if v.room == house.stairs_room and not v.stair and v.door < 0)
    events = path_events(house, [base] + stair, 0.0)
    assert any(e.kind == "stairs" and e.detail == "up" for e in events)


def test_unseen_houses_look_different_than_view_noise() -> None:
    cfg = RenderConfig(feature_dim=64)
    enc = FeatureEncoder(cfg)
    house = build_house("h", np.random.default_rng(1))
    sem = semantic_panorama(house, 0).reshape(-1, SEMANTIC_DIM)
    style_a, style_b = enc.house_style(np.random.default_rng(10)), enc.house_style(np.random.default_rng(11))
    a1 = enc(sem, np.random.default_rng(0), style_a)
    a2 = enc(sem, np.random.default_rng(1), style_a)
    b1 = enc(sem, np.random.default_rng(0), style_b)
    noise = np.linalg.norm(a1 - a2)
    assert np.linalg.norm(a1 - b1) > 2 * noise > 0
    assert (a1 >= 0).all() and a1.dtype == np.float32


def test_unseen_houses_defeat_a_room_type_probe_fitted_on_seen_ones() -> None:
    """The appearance gap, measured: a probe reads room types in held-out viewpoints of seen houses far
    better than in unseen houses (the default world's figures are in stats.json)."""
    from rcm_world.appearance import room_type_probe
    from rcm_world.render import render_house
    enc = FeatureEncoder(RenderConfig(feature_dim=128))
    houses = [build_house(f"h{i}", np.random.default_rng([0, i])) for i in range(16)]
    roles = ["train"] * 12 + ["val_unseen"] * 4
    shared = enc.house_style(np.random.default_rng(99))
    probes = {}
    for name, style in (("own", None), ("shared", shared)):
        feats = [render_house(h, enc, np.random.default_rng([0, i, 1]), style) for i, h in enumerate(houses)]
        probes[name] = room_type_probe(houses, feats, roles, np.random.default_rng(0))
    p = probes["own"]
    assert p["fit_viewpoints"] > 300 and p["unseen_viewpoints"] > 100
    assert p["seen_heldout_pct"] > 60 and p["seen_heldout_pct"] > p["unseen_pct"] + 25
    # control: the same houses in one shared appearance leave no gap, so the gap is the appearance
    c = probes["shared"]
    assert c["unseen_pct"] > c["seen_heldout_pct"] - 10 and c["unseen_pct"] > p["unseen_pct"] + 25


def test_per_house_standardisation_gives_each_channel_mean_0_and_std_1() -> None:
    from rcm_world.appearance import standardise_per_house
    f = np.random.default_rng(0).gamma(2.0, 1.0, (7, 36, 5)).astype(np.float32) * np.arange(1, 6)
    z = standardise_per_house(f)
    assert z.shape == f.shape and z.dtype == np.float32
    np.testing.assert_allclose(z.reshape(-1, 5).mean(0), 0, atol=1e-5)
    np.testing.assert_allclose(z.reshape(-1, 5).std(0), 1, atol=1e-4)
    np.testing.assert_allclose(standardise_per_house(3 * f + 2), z, atol=1e-4)  # a per-channel affine change vanishes


def test_features_tell_views_apart(tiny_world: Path) -> None:
    ds = R2RDataset(tiny_world, ("train",))
    f = ds.features.reshape(-1, ds.feature_dim)
    assert ds.feature_dim == PRESETS["tiny"].render.feature_dim
    assert np.isfinite(f).all() and f.std(0).mean() > 0.01
    pano = ds.features[0]
    assert np.linalg.norm(pano[12] - pano[18]) > 0  # opposite views differ


def test_cli_rejects_bad_dimension_cleanly(tmp_path: Path) -> None:
    import subprocess
    import sys
    run = subprocess.run([sys.executable, "-m", "rcm_world.generate", "--preset", "tiny", "--out",
                          str(tmp_path), "--feature-dim", "0"], capture_output=True, text=True)
    assert run.returncode == 2 and "Traceback" not in run.stderr and "--feature-dim 0" in run.stderr


def test_cli_sets_the_training_paths_per_house(tmp_path: Path) -> None:
    import subprocess
    import sys
    bad = subprocess.run([sys.executable, "-m", "rcm_world.generate", "--preset", "tiny", "--out", str(tmp_path / "x"),
                          "--train-paths-per-house", "0"], capture_output=True, text=True)
    assert bad.returncode == 2 and "Traceback" not in bad.stderr and "--train-paths-per-house 0" in bad.stderr
    run = subprocess.run([sys.executable, "-m", "rcm_world.generate", "--preset", "tiny", "--out", str(tmp_path / "w"),
                          "--train-paths-per-house", "9", "--quiet"], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    train = json.loads((tmp_path / "w" / "R2R_train.json").read_text())
    houses = PRESETS["tiny"].train_houses
    assert len(train) == 9 * houses  # one R2R item (path) per sampled path; the preset draws 6


def items(folder: Path, split: str) -> list[dict]:
    """The R2R items (one per path) of a world's split file."""
    return json.loads((folder / f"R2R_{split}.json").read_text())


def _bad_override(tmp_path: Path, option: str, value: str) -> None:
    import subprocess
    import sys
    bad = subprocess.run([sys.executable, "-m", "rcm_world.generate", "--preset", "tiny", "--out", str(tmp_path / "x"),
                          option, value], capture_output=True, text=True)
    assert bad.returncode == 2 and "Traceback" not in bad.stderr and f"{option} {value}" in bad.stderr


def test_extra_training_houses_leave_the_unseen_houses_as_they_were(tmp_path: Path, tiny_world: Path) -> None:
    _bad_override(tmp_path, "--extra-train-houses", "-1")
    stats = generate(tmp_path / "w", replace(PRESETS["tiny"], extra_train_houses=2), seed=0, verbose=False)
    assert stats["houses_per_role"]["train"] == PRESETS["tiny"].train_houses + 2

    for split in ("val_unseen", "test"):  # the same houses, paths and instructions
        assert items(tmp_path / "w", split) == items(tiny_world, split)
    before = {i["scan"] for i in items(tiny_world, "train")}
    after = {i["scan"] for i in items(tmp_path / "w", "train")}
    assert before < after and len(after - before) == 2
    assert not after & {i["scan"] for i in items(tiny_world, "val_unseen") + items(tiny_world, "test")}


def test_extra_unseen_houses_leave_every_other_house_as_it_was(tmp_path: Path, tiny_world: Path) -> None:
    _bad_override(tmp_path, "--extra-unseen-houses", "1001")
    stats = generate(tmp_path / "w", replace(PRESETS["tiny"], extra_unseen_houses=2), seed=0, verbose=False)
    assert stats["houses_per_role"]["val_unseen"] == PRESETS["tiny"].unseen_houses + 2

    for split in ("train", "val_seen", "test"):  # the same houses, paths, ids and instructions
        assert items(tmp_path / "w", split) == items(tiny_world, split)
    before, after = items(tiny_world, "val_unseen"), items(tmp_path / "w", "val_unseen")
    assert after[:len(before)] == before
    new_scans = {i["scan"] for i in after[len(before):]}
    others = {i["scan"] for i in items(tiny_world, "train") + items(tiny_world, "test")}
    assert len(new_scans) == 2 and not new_scans & others
    # with extra training houses as well, the extra unseen houses are the same ones
    both = generate(tmp_path / "b", replace(PRESETS["tiny"], extra_unseen_houses=2, extra_train_houses=1), seed=0,
                    verbose=False)
    assert both["houses"] == stats["houses"] + 1
    assert [i["instructions"] for i in items(tmp_path / "b", "val_unseen")[len(before):]] == \
        [i["instructions"] for i in after[len(before):]]
    assert {i["scan"] for i in items(tmp_path / "b", "val_unseen")} == {i["scan"] for i in after}


def test_a_partial_listener_hears_only_its_words() -> None:
    from rcm_world.grounding import PARTIAL_LISTENERS, _pick, mask, partial_descriptions

    heard = mask({"left", "kitchen"})
    paths = [mask({"left", "bedroom"}), mask({"right", "kitchen"})]
    partial = partial_descriptions(paths)
    assert _pick(heard & mask(PARTIAL_LISTENERS["turns_only"]), partial["turns_only"]).tolist() == [1.0, 0.0]
    assert _pick(heard & mask(PARTIAL_LISTENERS["names_only"]), partial["names_only"]).tolist() == [0.0, 1.0]
    assert _pick(heard, paths).tolist() == [0.5, 0.5]  # the whole listener: one word each, a tie


def test_the_shipped_checkpoints_read_the_default_world(default_world: tuple[Path, dict]) -> None:
    """The shipped navigator and critic were trained on the default world: they load as models of this
    version and hold its training vocabulary and feature size, so a change to the generator's words or
    features that would make the nodes refuse `make demo`'s data fails here first."""
    from rcm_core.checkpoint import CheckpointError, load_model
    from rcm_core.critic import CriticConfig, MatchingCritic
    from rcm_core.model import Navigator, NavigatorConfig
    from rcm_core.vocabulary import Vocabulary
    from rcm_critic_node.scorer import DEFAULT_CHECKPOINT as CRITIC
    from rcm_navigator_node.decider import DEFAULT_CHECKPOINT as NAVIGATOR
    from rcm_trainer.context import training_vocabulary

    from rcm_trainer.config import load_config

    ds = R2RDataset(default_world[0], ("train",), load_features=False)
    vocab = training_vocabulary(ds, load_config(None, []).common.min_word_count)
    dim = PRESETS["default"].render.feature_dim
    for path, kind, factory, config in ((NAVIGATOR, "navigator", Navigator, NavigatorConfig),
                                        (CRITIC, "critic", MatchingCritic, CriticConfig)):
        model, words, blob = load_model(path, kind, factory, config, feature_dim=dim, vocab=vocab)
        assert words.words == vocab.words and blob["feature_dim"] == dim
        assert sum(p.numel() for p in model.parameters()) > 1_000_000
    with pytest.raises(CheckpointError, match="vocabulary"):  # the check above can fail
        load_model(NAVIGATOR, "navigator", Navigator, NavigatorConfig, vocab=Vocabulary(vocab.words[:-1]))
