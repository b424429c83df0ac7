"""Seeds kept under results/ against stale summaries in a run directory: nothing recorded is lost.

Uses pipeline v12's committed seed summaries (results/v12/seed*/), so no stage is trained."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
from rcm_trainer.cli import _take_kept_seed, main
from rcm_trainer.pipeline import WORLD_V4, run_seed, trained_config, world_fingerprint

from rcm_trainer.config import load_config

REPO = Path(__file__).resolve().parents[1]
KEPT = REPO / "results" / "v12"


def _copy_kept(dst: Path, seeds: tuple[int, ...] = (0, 1)) -> None:
    """v12's kept seeds, recording the configuration `--schedule long` has now (whether v12's own
    still equals it is the last test's question)."""
    config = trained_config(load_config(schedule="long"))
    for s in seeds:
        shutil.copytree(KEPT / f"seed{s}", dst / f"seed{s}")
        summary = json.loads((dst / f"seed{s}" / "summary.json").read_text())
        (dst / f"seed{s}" / "summary.json").write_text(json.dumps({**summary, "config": config}))


def test_a_run_folder_summary_that_is_not_json_is_named(tmp_path: Path) -> None:
    (tmp_path / "seed3").mkdir()
    (tmp_path / "seed3" / "summary.json").write_text('{"rows": {')  # cut
    with pytest.raises(ValueError, match=r"seed3/summary.json: not a seed summary"):
        run_seed(load_config(), 3, tmp_path, log=lambda _: None)


@pytest.mark.skipif(not (KEPT / "seed0" / "summary.json").exists(), reason="results/v12 is not in this tree")
def test_a_stale_run_summary_does_not_drop_the_kept_configuration(tmp_path: Path,
                                                                  capsys: pytest.CaptureFixture) -> None:
    runs, res = tmp_path / "runs", tmp_path / "res"
    _copy_kept(res)
    _copy_kept(runs)
    # seed 0's run directory holds a copy from before configurations and choices were recorded
    stale = json.loads((runs / "seed0" / "summary.json").read_text())
    kept0 = json.loads((res / "seed0" / "summary.json").read_text())
    assert kept0["config"] and kept0["selected"]
    del stale["config"], stale["selected"]
    (runs / "seed0" / "summary.json").write_text(json.dumps(stale))
    argv = ["pipeline", "--schedule", "long", "--data", str(tmp_path / "no_world"), "--out", str(runs),
            "--seeds", "0", "1", "--results", str(res), "--set", "common.progress=false"]
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert "records no configuration" in out and "taken from there" in out
    for s in (0, 1):  # the kept summaries keep what they recorded, the run directory has it back
        again = json.loads((res / f"seed{s}" / "summary.json").read_text())
        original = json.loads((KEPT / f"seed{s}" / "summary.json").read_text())
        assert again["config"] == trained_config(load_config(schedule="long")), s
        assert again["selected"] == original["selected"], s
    assert json.loads((runs / "seed0" / "summary.json").read_text())["config"] == kept0["config"]
    assert "is trained" not in out  # neither seed trains (there is no world to train on)
    tables = json.loads((res / "tables.json").read_text())
    assert [p["selected"] for p in tables["per_seed"]] == [kept0["selected"], original["selected"]]


@pytest.mark.skipif(not (KEPT / "seed0" / "summary.json").exists(), reason="results/v12 is not in this tree")
def test_a_run_summary_with_other_rows_is_not_replaced(tmp_path: Path) -> None:
    from rcm_trainer.pipeline import trained_config

    from rcm_trainer.config import load_config

    runs, res = tmp_path / "runs", tmp_path / "res"
    _copy_kept(res, (0,))
    _copy_kept(runs, (0,))
    other = json.loads((runs / "seed0" / "summary.json").read_text())
    del other["config"]
    other["rows"]["RCM"]["val_unseen"]["success"] = 0.0  # another training than the kept one
    (runs / "seed0" / "summary.json").write_text(json.dumps(other))
    _take_kept_seed(runs / "seed0", res / "seed0", trained_config(load_config(schedule="long")))
    assert "config" not in json.loads((runs / "seed0" / "summary.json").read_text())
    # a kept summary that is not JSON is named, not a traceback
    (res / "seed0" / "summary.json").write_text("{cut")
    with pytest.raises(ValueError, match=r"seed0/summary.json: not a seed summary"):
        _take_kept_seed(runs / "seed0", res / "seed0", {})


@pytest.mark.skipif(not (KEPT / "seed0" / "summary.json").exists(), reason="results/v12 is not in this tree")
def test_the_kept_v12_seeds_match_the_long_schedule() -> None:
    """`make results-long` takes v12's finished seeds only while `--schedule long` trains what they
    record: a configuration key added or changed without a new results directory would make it train
    them again, hours each."""
    config = trained_config(load_config(schedule="long"))
    for summary in sorted(KEPT.glob("seed*/summary.json")):
        assert json.loads(summary.read_text())["config"] == config, summary
    assert trained_config(load_config(schedule="long"), WORLD_V4) == config  # they ran on world v4
    # a key added since is left out only at its earlier behaviour: any other value is recorded
    assert "select" not in config["critic"]
    other = trained_config(load_config(sets=["critic.select=near_miss_win"], schedule="long"))
    assert other["critic"]["select"] == "near_miss_win" and other != config


@pytest.mark.skipif(not (KEPT / "seed0" / "summary.json").exists(), reason="results/v12 is not in this tree")
def test_a_seed_kept_from_another_world_is_trained_again(tmp_path: Path, tiny_world: Path,
                                                         capsys: pytest.CaptureFixture) -> None:
    """common.data is a path, and world v5 took world v4's: the splits' fingerprint tells them apart."""
    world = world_fingerprint(tiny_world)
    assert world == world_fingerprint(tiny_world) and len(world) == 16 and world != WORLD_V4
    assert world_fingerprint(tmp_path / "no_world") is None
    (tmp_path / "w").mkdir()
    for split in ("train", "val_seen", "val_unseen", "test"):
        shutil.copyfile(tiny_world / f"R2R_{split}.json", tmp_path / "w" / f"R2R_{split}.json")
    assert world_fingerprint(tmp_path / "w") == world
    (tmp_path / "w" / "R2R_test.json").write_text("[]")
    assert world_fingerprint(tmp_path / "w") != world
    runs, res = tmp_path / "runs", tmp_path / "res"
    _copy_kept(res, (0,))  # records world v4's configuration (no fingerprint)
    config = trained_config(load_config(schedule="long"), world)
    assert config["world"] == world
    _take_kept_seed(runs / "seed0", res / "seed0", config)
    assert "trained on another world" in capsys.readouterr().out
    assert not (runs / "seed0" / "summary.json").exists()
    _take_kept_seed(runs / "seed0", res / "seed0", trained_config(load_config(schedule="long"), WORLD_V4))
    assert (runs / "seed0" / "summary.json").exists()
