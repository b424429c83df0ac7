"""The stage logs' one writer and one reader: a sitting killed mid-record loses that record only,
for every consumer (model selection, the critic's figures, progress, the curves)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from rcm_trainer import stage_log


def _killed_mid_record(path: Path, records: list[dict]) -> None:
    """What a run leaves when its sitting ends while it writes the record after `records`."""
    for r in records:
        stage_log.append(path, r)
    with path.open("a") as f:
        f.write('{"time": 17.5, "iteration": 9, "lo')


def test_a_record_after_a_cut_line_starts_a_line_of_its_own_and_only_the_cut_one_is_lost(tmp_path: Path) -> None:
    log = tmp_path / "sl_rcm.log.jsonl"
    assert stage_log.read(log) == []  # not started
    _killed_mid_record(log, [{"iteration": 1, "loss": 2.0}, {"iteration": 2, "loss": 1.5, "val_spl": 0.1}])
    stage_log.append(log, {"iteration": 3, "loss": 1.0})  # the next sitting resumes
    lines = log.read_text().splitlines()
    assert len(lines) == 4 and lines[2].endswith('"lo') and json.loads(lines[3])["iteration"] == 3
    recs = stage_log.read(log)
    assert [r["iteration"] for r in recs] == [1, 2, 3] and all(isinstance(r["time"], float) for r in recs)


def test_a_log_from_before_the_rule_keeps_the_record_glued_to_a_cut_one(tmp_path: Path) -> None:
    log = tmp_path / "critic.log.jsonl"
    log.write_text('{"time": 1, "iteration": 1, "loss": 3}\n'
                   '{"time": 2, "itera{"time": 3, "iteration": 2, "loss": 2}\n')
    assert [r["iteration"] for r in stage_log.read(log)] == [1, 2]


@pytest.mark.parametrize("line", ["not json", "[1, 2]", "{broken}", "7"])
def test_a_line_that_no_run_writes_is_named_by_file_and_line(tmp_path: Path, line: str) -> None:
    log = tmp_path / "rl_rcm.log.jsonl"
    log.write_text('{"time": 1, "iteration": 1, "loss": 3}\n' + line + "\n")
    with pytest.raises(ValueError, match=r"rl_rcm\.log\.jsonl:2: not a JSON record"):
        stage_log.read(log)


def test_every_reader_of_the_logs_survives_a_cut_line_in_the_middle(tmp_path: Path) -> None:
    from rcm_trainer.critic_stage import critic_info_from_log
    from rcm_trainer.pipeline import selected_iterations
    from rcm_trainer.plots import training_curves
    from rcm_trainer.progress import read_fit_log

    _killed_mid_record(tmp_path / "rl_rcm.log.jsonl", [
        {"iteration": 0, "val_spl": 0.30}, {"iteration": 1, "loss": 1.0, "val_spl": 0.35}])
    stage_log.append(tmp_path / "rl_rcm.log.jsonl", {"iteration": 2, "loss": 0.9, "val_spl": 0.32})
    _killed_mid_record(tmp_path / "critic.log.jsonl", [{"stage": "critic", "iteration": 5, "loss": 2.0,
                                                        "val_perplexity": 4.0}])
    stage_log.append(tmp_path / "critic.log.jsonl", {"stage": "critic", "iteration": 10, "loss": 1.8,
                                                     "val_perplexity": 3.5})
    assert selected_iterations(tmp_path, ("rl_rcm",)) == {
        "rl_rcm": {"iteration": 1, "val_spl": 0.35, "start_val_spl": 0.30}}
    assert critic_info_from_log(tmp_path / "critic.log.jsonl") == {"val_seen_perplexity": 3.5, "iterations": 10}
    assert [r["iteration"] for r in read_fit_log(tmp_path / "rl_rcm.log.jsonl")] == [0, 1, 2]
    out = training_curves(tmp_path, tmp_path / "curves.png")
    assert out.stat().st_size > 1000
