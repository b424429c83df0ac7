"""A seed trained and evaluated in lanes (`common.lanes`, real processes side by side) against the same
seed in one process: the same models and the same tables; a job that fails in its lane stops the run,
named."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
from conftest import SMALL_MODEL, small_config
from rcm_trainer.lanes import LANE_ORDER, LaneError, lane_config, train_in_lanes
from rcm_trainer.pipeline import run_seed
from rcm_trainer.seed_stages import EVAL_INPUTS, JOB_INPUTS, STAGE_INPUTS, evaluation_file, stage_output

SHORT = ("common.eval_every=2", "critic.iterations=2", "supervised.iterations=3", "rl.iterations=2",
         "sil.iterations=2", "sil.explore_limit=8", "sil.unseen_passes=0", "augment.paths_per_house=2")


def _weights(path: Path) -> dict[str, torch.Tensor]:
    return torch.load(path, map_location="cpu", weights_only=True)["state_dict"]


def test_every_job_has_its_place_in_the_lane_order() -> None:
    assert sorted(LANE_ORDER) == sorted(JOB_INPUTS)


def test_the_jobs_train_the_stages_the_logs_name_in_their_order() -> None:
    from rcm_trainer.stage_log import PIPELINE_STAGES  # what `rcm_train progress` reads, in this order
    assert [s for s in STAGE_INPUTS if s != "augment"] == [stage for stage, _ in PIPELINE_STAGES]


def test_two_lanes_train_and_evaluate_what_one_process_does(tiny_world: Path, tmp_path: Path) -> None:
    one = small_config(tiny_world, tmp_path / "one", "common.threads=1", *SHORT)
    alone = run_seed(one, 0, tmp_path / "one", log=lambda _: None)
    lanes = small_config(tiny_world, tmp_path / "two", "common.threads=2", "common.lanes=2", *SHORT)
    assert lane_config(lanes).common.threads == 1 and lane_config(lanes).common.lanes == 1
    said: list[str] = []
    side_by_side = run_seed(lanes, 0, tmp_path / "two", log=said.append)
    assert any("2 running" in line for line in said), said  # two jobs did run at once
    assert sum("started in a lane" in line for line in said) == len(JOB_INPUTS)  # the evaluations too
    for stage in STAGE_INPUTS:
        a, b = stage_output(tmp_path / "one" / "seed0", stage), stage_output(tmp_path / "two" / "seed0", stage)
        if stage == "augment":  # the speaker's paths, spoken in a lane of their own
            assert json.loads(a.read_text())["episodes"] == json.loads(b.read_text())["episodes"]
            continue
        wa, wb = _weights(a), _weights(b)
        assert wa.keys() == wb.keys()
        for key in wa:
            assert torch.equal(wa[key], wb[key]), (stage, key)
    for part in ("rows", "language"):
        assert side_by_side[part] == alone[part], part
    assert side_by_side["timings"].keys() == alone["timings"].keys()
    # the stage records come with the stages loaded from their lanes' checkpoints
    assert side_by_side["stages"]["rl_rcm"]["history"] == alone["stages"]["rl_rcm"]["history"]
    assert side_by_side["stages"]["critic_check"] == alone["stages"]["critic_check"]
    assert side_by_side["lanes"] == 2 and side_by_side["wall_seconds"] > 0
    # the lanes' evaluation files went into the summary and are gone
    assert not any(evaluation_file(tmp_path / "two" / "seed0", job).exists() for job in EVAL_INPUTS)


def test_a_job_failing_in_its_lane_stops_the_run_and_is_named(tiny_world: Path, tmp_path: Path) -> None:
    cfg = small_config(tiny_world, tmp_path, "common.threads=2", "common.lanes=2", *SHORT)
    out = tmp_path / "seed0"
    out.mkdir()
    (out / "critic.pt").write_bytes(b"not a checkpoint")  # the critic 'finished', but cannot be read
    with pytest.raises(LaneError, match="seed 0, augment: its lane process exited with 1"):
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
    assert last.startswith("rcm_train: seed 0, augment: its lane process exited with 1"), last
    # the run recorded what it was started with before its first seed (`rcm_train progress` reads it)
    record = json.loads((tmp_path / "runs" / "pipeline_config.json").read_text())
    assert record["command"].startswith("rcm_train pipeline --data") and record["config"]["common"]["lanes"] == 2


def test_a_kept_evaluation_is_read_only_while_its_checkpoints_are_unchanged(tmp_path: Path) -> None:
    import os

    from rcm_trainer.seed_stages import _input_stats, read_evaluation
    checkpoint = tmp_path / "sl_seq2seq.pt"
    checkpoint.write_bytes(b"weights")
    job = "eval sl_seq2seq"
    kept = {"result": {"rows": {"val_seen": {"success": 0.5}}}, "timings": {"eval seq2seq val_seen": 1.5}}
    evaluation_file(tmp_path, job).write_text(json.dumps({"inputs": _input_stats(tmp_path, job), **kept}))
    assert read_evaluation(tmp_path, job) == kept
    st = checkpoint.stat()
    os.utime(checkpoint, ns=(st.st_atime_ns, st.st_mtime_ns + 1))  # the stage was trained again
    assert read_evaluation(tmp_path, job) is None
    evaluation_file(tmp_path, job).write_text('{"inputs": ')  # cut short
    assert read_evaluation(tmp_path, job) is None
    checkpoint.unlink()
    assert read_evaluation(tmp_path, job) is None  # its stage's checkpoint is gone


def test_the_speaker_follower_stage_runs_to_its_own_cap(tiny_world: Path, tmp_path: Path) -> None:
    """`supervised.speaker_follower_iterations` caps `sl_seq2seq_aug` alone; the other supervised stages
    keep `supervised.iterations`, and the stages after it see the configuration unchanged."""
    from rcm_trainer.seed_stages import SeedStages, seed_context

    cfg = small_config(tiny_world, tmp_path, "common.threads=1", *SHORT, "supervised.patience=100",
                       "supervised.speaker_follower_iterations=5")
    stages = SeedStages(seed_context(cfg, 0, tmp_path), log=lambda _: None)
    stages.get("sl_seq2seq_aug")
    stages.get("sl_seq2seq")
    assert stages.info["sl_seq2seq_aug"]["iterations"] == 5
    assert stages.info["sl_seq2seq"]["iterations"] == 3
    assert [h["iteration"] for h in stages.info["sl_seq2seq_aug"]["history"]] == [0, 2, 4, 5]
    assert stages.ctx.cfg.supervised.iterations == 3
    with pytest.raises(ValueError, match="supervised.speaker_follower_iterations"):
        small_config(tiny_world, tmp_path, "supervised.speaker_follower_iterations=-1")
