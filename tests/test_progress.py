"""`rcm_train progress` on hand-written run directories: resumed logs, pauses, early stopping, caps."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from rcm_trainer.cli import main
from rcm_trainer.progress import seed_progress
from rcm_trainer.stage_log import PIPELINE_STAGES

from rcm_trainer.config import load_config


def _log(path: Path, records: list[tuple[int, float, float | None]], key: str = "val_spl") -> None:
    """records: (iteration, time, validation score or None); appended, as a resumed stage does."""
    with path.open("a") as f:
        for it, t, val in records:
            f.write(json.dumps({"time": t, "stage": path.name.split(".")[0], "iteration": it, "loss": 1.0,
                                **({key: val} if val is not None else {})}) + "\n")


def test_progress_reads_a_resumed_stage_and_estimates_what_is_left(tmp_path: Path) -> None:
    cfg = load_config(sets=["common.eval_every=10", "critic.iterations=20", "supervised.iterations=100",
                            "supervised.patience=3", "rl.iterations=40", "sil.iterations=5"])
    run = tmp_path / "seed2"
    run.mkdir()
    (run / "critic.pt").write_bytes(b"")  # finished: its checkpoint is there, whatever its log says
    _log(run / "critic.log.jsonl", [(i, float(i), None) for i in range(1, 11)], "val_perplexity")
    # sl_rcm: 2 s an iteration, evaluations at 10, 20, 30; the state saved at 30, then 31-34 logged,
    # the run killed, resumed at 31 after a long gap, 31-36 at 2 s again; best SPL at 20
    first = [(i, 2.0 * i, {10: 0.3, 20: 0.5, 30: 0.4}.get(i)) for i in range(1, 35)]
    _log(run / "sl_rcm.log.jsonl", first)
    _log(run / "sl_rcm.log.jsonl", [(i, 10_000 + 2.0 * i, None) for i in range(31, 37)])
    with (run / "sl_rcm.log.jsonl").open("a") as f:
        f.write('{"time": 1')  # a last line cut by the kill
    report = seed_progress(cfg, run)
    phases = {p["name"]: p for p in report["phases"]}
    assert [p["name"] for p in report["phases"]] == [s for s, _ in PIPELINE_STAGES]
    assert phases["critic"]["done"] and phases["critic"]["left_at_most"] == 0
    sl = phases["sl_rcm"]
    assert not sl["done"] and sl["iteration"] == 36
    assert sl["best"] == pytest.approx(0.5) and sl["best_iteration"] == 20 and sl["evaluations_since_best"] == 1
    assert sl["seconds_per_iteration"] == pytest.approx(2.0)  # the gap between sittings left out
    assert sl["left_at_most"] == 100 - 36
    assert sl["left_at_least"] == 20 + 3 * 10 - 36  # two more evaluations without a gain end it at 50
    # a stage not started: three evaluations after its start's at the least, its cap at the most;
    # supervised ones take sl_rcm's rate, RL and SIL are unmeasured
    assert (phases["sl_seq2seq"]["left_at_least"], phases["sl_seq2seq"]["left_at_most"]) == (30, 100)
    # the Speaker-Follower stage runs to a cap of its own when one is set
    assert phases["sl_seq2seq_aug"]["left_at_most"] == 100
    sf_cfg = load_config(sets=["supervised.iterations=100", "supervised.speaker_follower_iterations=150"])
    sf = seed_progress(sf_cfg, run)
    assert {p["name"]: p["left_at_most"] for p in sf["phases"]}["sl_seq2seq_aug"] == 150
    assert phases["rl_rcm"]["left_at_most"] == 40
    assert report["seconds_left_at_least"] == pytest.approx(2.0 * (14 + 30 + 30))
    assert report["seconds_left_at_most"] == pytest.approx(2.0 * (64 + 100 + 100))
    assert "rl_rcm" in report["unmeasured"] and "sl_seq2seq" not in report["unmeasured"]


def test_progress_early_stopped_and_fixed_length_stages(tmp_path: Path) -> None:
    cfg = load_config(sets=["common.eval_every=10", "rl.iterations=100", "rl.patience=2", "sil.iterations=5",
                            "sil.rounds=2", "sil.unseen_passes=0"])
    run = tmp_path / "seed0"
    run.mkdir()
    # rl_rcm's evaluations never beat iteration 10: two without a gain stop it at 30, before its cap
    _log(run / "rl_rcm.log.jsonl", [(i, float(i), {10: 0.5, 20: 0.4, 30: 0.45}.get(i)) for i in range(1, 31)])
    # rl_seq2seq's never beat its warm start, evaluated at iteration 0 (a record without a loss)
    with (run / "rl_seq2seq.log.jsonl").open("w") as f:
        f.write(json.dumps({"time": 0.0, "stage": "rl_seq2seq", "iteration": 0, "val_spl": 0.6}) + "\n")
    _log(run / "rl_seq2seq.log.jsonl", [(i, float(i), {10: 0.5, 20: 0.55}.get(i)) for i in range(1, 21)])
    # SIL (unseen) has no validation score: it runs its iterations, per round
    _log(run / "sil_unseen_val.log.jsonl", [(i, float(i), None) for i in range(1, 6)])
    _log(run / "sil_unseen_val_round2.log.jsonl", [(i, float(i), None) for i in range(1, 3)])
    phases = {p["name"]: p for p in seed_progress(cfg, run)["phases"]}
    assert phases["rl_rcm"]["done"] and phases["rl_rcm"]["best_iteration"] == 10
    assert phases["rl_seq2seq"]["done"] and phases["rl_seq2seq"]["iteration"] == 20
    assert (phases["rl_seq2seq"]["best"], phases["rl_seq2seq"]["best_iteration"]) == (0.6, 0)
    assert phases["sil_unseen_val"]["done"] and not phases["sil_unseen_val"]["scored"]
    assert phases["sil_unseen_val_round2"]["left_at_least"] == phases["sil_unseen_val_round2"]["left_at_most"] == 3
    assert "sil_train_round2" in phases and phases["sil_train"]["scored"]


def test_progress_cli(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "runs"
    (out / "seed0").mkdir(parents=True)
    (out / "seed0" / "summary.json").write_text("{}")
    (out / "seed1").mkdir()
    _log(out / "seed1" / "critic.log.jsonl", [(i, 1.5 * i, None) for i in range(1, 5)], "val_perplexity")
    argv = ["progress", "--out", str(out), "--set", "critic.iterations=10", "--json", str(tmp_path / "p.json")]
    assert main(argv) == 0
    text = capsys.readouterr().out
    assert f"{out / 'seed0'}: finished" in text
    assert "critic" in text and "4 / 10" in text and "6-6 left" in text and "1.50 s/it" in text
    report = json.loads((tmp_path / "p.json").read_text())
    assert report[1]["phases"][0]["left_at_most"] == 6
    # a directory that is not a pipeline's --out, or a corrupt log: one readable line, exit 1
    assert main(["progress", "--out", str(tmp_path / "none")]) == 1
    assert "no such run directory" in capsys.readouterr().err
    (out / "seed1" / "critic.log.jsonl").write_text('not json\n{"time": 1, "iteration": 1, "loss": 1}\n')
    assert main(["progress", "--out", str(out)]) == 1
    assert "critic.log.jsonl:1: not a JSON record" in capsys.readouterr().err


def test_sil_unseen_caps_come_from_its_split_before_its_exploration_logs_them(tmp_path: Path,
                                                                             tiny_world: Path) -> None:
    import json as _json
    cfg = load_config(sets=[f"common.data={tiny_world}", "common.batch_size=16", "sil.iterations=5",
                            "sil.unseen_passes=3"])
    run = tmp_path / "seed0"
    run.mkdir()
    caps = {p["name"]: p["cap"] for p in seed_progress(cfg, run)["phases"]}
    n = {s: sum(len(i["instructions"]) for i in _json.loads((tiny_world / f"R2R_{s}.json").read_text()))
         for s in ("val_unseen", "test")}
    assert caps["sil_unseen_val"] == round(3 * n["val_unseen"] / min(16, n["val_unseen"])) != 5
    assert caps["sil_unseen_test"] == round(3 * n["test"] / min(16, n["test"]))
    assert caps["sil_train"] == 5  # early-stopped within sil.iterations
    # once the exploration has logged its length, that is the cap; without the split, sil.iterations
    (run / "sil_unseen_val.log.jsonl").write_text(_json.dumps({"time": 1.0, "stage": "sil_unseen_val", "explored": 7,
                                                               "round": 1, "iterations": 9}) + "\n")
    elsewhere = load_config(sets=[f"common.data={tmp_path / 'none'}", "sil.iterations=5"])
    caps = {p["name"]: p["cap"] for p in seed_progress(elsewhere, run)["phases"]}
    assert caps["sil_unseen_val"] == 9 and caps["sil_unseen_test"] == 5


def test_progress_reads_the_caps_the_pipeline_recorded(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A pipeline run records its configuration in its --out; `progress` without flags reads the caps
    from it, and with flags that differ says where."""
    from rcm_trainer.progress import RUN_CONFIG, record_run_config

    out = tmp_path / "runs"
    (out / "seed1").mkdir(parents=True)
    _log(out / "seed1" / "sl_seq2seq_aug.log.jsonl", [(i, 2.0 * i, None) for i in range(1, 5)])
    started = load_config(sets=["supervised.speaker_follower_iterations=2000", "rl.iterations=600",
                                f"common.out={out}", "common.lanes=1"])
    record_run_config(out, started, "rcm_train pipeline --set supervised.speaker_follower_iterations=2000")
    assert json.loads((out / RUN_CONFIG).read_text())["config"]["rl"]["iterations"] == 600

    def caps(*flags: str) -> dict[str, int]:
        assert main(["progress", "--out", str(out), *flags, "--json", str(tmp_path / "p.json")]) == 0
        return {p["name"]: p["cap"] for p in json.loads((tmp_path / "p.json").read_text())[0]["phases"]}

    recorded = caps()
    assert "caps from" in capsys.readouterr().out
    assert recorded["sl_seq2seq_aug"] == 2000 and recorded["rl_rcm"] == 600
    assert recorded["sl_rcm"] == load_config().supervised.iterations
    given = caps("--set", "rl.iterations=50")  # flags given: they decide, and the note names every difference
    text = capsys.readouterr().out
    assert given["rl_rcm"] == 50 and given["sl_seq2seq_aug"] == load_config().supervised.iterations
    assert "rl.iterations" in text and "supervised.speaker_follower_iterations" in text
    assert "common.lanes" not in text  # the machine's settings are not differences
    # a record that is not one: one readable line naming the file, exit 1
    (out / RUN_CONFIG).write_text('{"command": "x"}')
    assert main(["progress", "--out", str(out)]) == 1
    assert f"{RUN_CONFIG}: not a run record" in capsys.readouterr().err
    (out / RUN_CONFIG).write_text(json.dumps({"config": {"rl": {"no_such_key": 1}}}))
    assert main(["progress", "--out", str(out)]) == 1
    assert "unknown key rl.no_such_key" in capsys.readouterr().err
