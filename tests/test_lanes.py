"""A seed's stages trained in lanes (`common.lanes`, real processes side by side) against the same seed
trained in one process: the same models, and a stage that fails in its lane stops the run, named."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
from conftest import SMALL_MODEL, small_config
from rcm_trainer.lanes import lane_config, train_in_lanes
from rcm_trainer.pipeline import STAGE_INPUTS, SeedStages, seed_context, stage_output

SHORT = ("common.eval_every=2", "critic.iterations=2", "supervised.iterations=3", "rl.iterations=2",
         "sil.iterations=2", "sil.explore_limit=8", "sil.unseen_passes=0", "augment.paths_per_house=2")


def _weights(path: Path) -> dict[str, torch.Tensor]:
    return torch.load(path, map_location="cpu", weights_only=True)["state_dict"]


def test_two_lanes_train_what_one_process_trains(tiny_world: Path, tmp_path: Path) -> None:
    one = small_config(tiny_world, tmp_path / "one", "common.threads=1", *SHORT)
    stages = SeedStages(seed_context(one, 0, tmp_path / "one"), log=lambda _: None)
    for stage in STAGE_INPUTS:  # in order, each handed the models the earlier ones left in memory
        stages.get(stage)
    lanes = small_config(tiny_world, tmp_path / "two", "common.threads=2", "common.lanes=2", *SHORT)
    assert lane_config(lanes).common.threads == 1 and lane_config(lanes).common.lanes == 1
    said: list[str] = []
    train_in_lanes(lanes, 0, tmp_path / "two", log=said.append)
    assert any("2 running" in line for line in said), said  # two stages did run at once
    for stage in STAGE_INPUTS:
        a, b = stage_output(tmp_path / "one" / "seed0", stage), stage_output(tmp_path / "two" / "seed0", stage)
        if stage == "augment":  # the speaker's paths, spoken in a lane of their own
            assert json.loads(a.read_text())["episodes"] == json.loads(b.read_text())["episodes"]
            continue
        wa, wb = _weights(a), _weights(b)
        assert wa.keys() == wb.keys()
        for key in wa:
            assert torch.equal(wa[key], wb[key]), (stage, key)
    # the summary's stage records come with a stage loaded from its lane's checkpoint
    loaded = SeedStages(seed_context(lanes, 0, tmp_path / "two"), log=lambda _: None)
    loaded.get("rl_rcm")
    assert loaded.info["rl_rcm"]["iterations"] == stages.info["rl_rcm"]["iterations"] == 2
    assert loaded.info["rl_rcm"]["history"] == stages.info["rl_rcm"]["history"]


def test_a_stage_failing_in_its_lane_stops_the_run_and_is_named(tiny_world: Path, tmp_path: Path) -> None:
    cfg = small_config(tiny_world, tmp_path, "common.threads=2", "common.lanes=2", *SHORT)
    out = tmp_path / "seed0"
    out.mkdir()
    (out / "critic.pt").write_bytes(b"not a checkpoint")  # the critic 'finished', but cannot be read
    with pytest.raises(RuntimeError, match="stage augment: its lane process exited with 1"):
        train_in_lanes(cfg, 0, tmp_path, log=lambda _: None)
    assert not stage_output(out, "augment").exists() and not (out / "sl_rcm.pt").exists()


def test_the_pipeline_command_names_a_failed_lane_in_one_line(tiny_world: Path, tmp_path: Path,
                                                             capsys: pytest.CaptureFixture) -> None:
    from rcm_trainer.cli import main
    (tmp_path / "runs" / "seed0").mkdir(parents=True)
    (tmp_path / "runs" / "seed0" / "critic.pt").write_bytes(b"")
    argv = ["pipeline", "--data", str(tiny_world), "--out", str(tmp_path / "runs"), "--seeds", "0",
            "--results", str(tmp_path / "results"), *[f"--set={s}" for s in (*SMALL_MODEL, *SHORT, "common.lanes=2",
                                                                            "common.progress=false")]]
    assert main(argv) == 1
    last = capsys.readouterr().err.strip().splitlines()[-1]
    assert last.startswith("rcm_train: seed 0, stage augment: its lane process exited with 1"), last
