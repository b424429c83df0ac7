"""The official metrics: published check values on a grid, hand-computed values on the hand-written scan."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import networkx as nx
import pytest
from conftest import vid
from hypothesis import given
from hypothesis import strategies as st
from rcm_core.dataset import R2RDataset
from rcm_core.errors import DataError
from rcm_core.metrics import cls, dtw, evaluate, ndtw, parse_results, sdtw


@pytest.fixture(scope="module")
def grid_dist():
    g = nx.grid_graph([3, 4])
    d = dict(nx.all_pairs_shortest_path_length(g))
    return lambda a, b: float(d[a][b])


def test_published_dtw_check_values(grid_dist) -> None:
    pred = [(0, 0), (1, 0), (2, 0), (3, 0)]
    ref = [(0, 0), (1, 0), (2, 1), (3, 2)]
    assert dtw(pred, ref, grid_dist) == pytest.approx(3.0)
    assert ndtw(pred, ref, grid_dist) == pytest.approx(0.778800783, abs=1e-9)
    assert sdtw(pred, ref, grid_dist) == pytest.approx(0.778800783, abs=1e-9)


def test_published_cls_check_value(grid_dist) -> None:
    ref = [(0, 0), (1, 0), (1, 1), (2, 1), (2, 2), (3, 2)]
    pred = [(0, 0), (0, 1), (1, 1), (2, 1), (3, 1), (3, 2)]
    assert cls(pred, ref, grid_dist) == pytest.approx(0.819949151, abs=1e-9)


def test_repeats_collapse_and_sdtw_threshold_is_inclusive(grid_dist) -> None:
    ref = [(0, 0), (1, 0), (2, 0)]
    assert ndtw([(0, 0), (0, 0), (1, 0), (1, 0), (2, 0)], ref, grid_dist) == pytest.approx(1.0)
    # ending exactly 3 from the goal keeps SDTW (<= 3), whereas SR uses a strict < 3
    far = [(0, 0), (1, 0), (0, 0), (0, 1), (0, 2)]  # ends at (0, 2): distance 4 from (2, 0)
    assert sdtw(far, ref, grid_dist) == 0.0
    end3 = [(0, 0), (0, 1), (0, 2), (1, 2)]  # distance 3 from (2, 0)
    assert sdtw(end3, ref, grid_dist, threshold=3.0) == pytest.approx(ndtw(end3, ref, grid_dist))


def _full_table_dtw(pred: list, ref: list, dist) -> float:
    """DTW as its definition writes it: the whole (n + 1) x (m + 1) table."""
    table = [[math.inf] * (len(ref) + 1) for _ in range(len(pred) + 1)]
    table[0][0] = 0.0
    for i in range(1, len(pred) + 1):
        for j in range(1, len(ref) + 1):
            table[i][j] = dist(pred[i - 1], ref[j - 1]) + min(table[i - 1][j], table[i][j - 1], table[i - 1][j - 1])
    return table[-1][-1]


@given(st.lists(st.integers(0, 11), max_size=12), st.lists(st.integers(0, 11), max_size=9))
def test_row_by_row_dtw_is_the_full_table_exactly(pred: list[int], ref: list[int]) -> None:
    """The metric's one-row-at-a-time DTW gives the full table's sums to the last bit (empty paths
    included: 0 for two empty ones, inf for one)."""
    def dist(a: int, b: int) -> float:  # a grid's Euclidean distance: irrational sums, so rounding shows
        return math.hypot(a % 4 - b % 4, a // 4 - b // 4) * 1.1

    assert dtw(pred, ref, dist) == _full_table_dtw(pred, ref, dist)
    if pred and ref:
        assert sdtw(pred, ref, dist, ndtw_value=ndtw(pred, ref, dist)) == sdtw(pred, ref, dist)


def _results(trajs: dict[str, list[str]]) -> list[dict]:
    return [{"instr_id": k, "trajectory": [[vid(n), 0.0, 0.0] for n in v]} for k, v in trajs.items()]


def test_hand_computed_episode_metrics(hand_dir: Path) -> None:
    ds = R2RDataset(hand_dir, ("val_seen",), load_features=False)
    res = parse_results(None, _results({"7_0": list("ABC"), "7_1": list("ABABCDE"), "7_2": list("AB")}))
    summary, scores = evaluate(res, ds, "val_seen")
    s0, s1, s2 = scores
    # reference A-B-C-D, l = 6 m; goal D
    assert (s0.nav_error, s0.success, s0.path_length, s0.spl) == pytest.approx((2.0, 1.0, 4.0, 1.0))
    assert (s1.nav_error, s1.oracle_error, s1.path_length) == pytest.approx((3.0, 0.0, 13.0))  # 2+2+2+2+2+3
    assert s1.success == 0.0 and s1.oracle_success == 1.0 and s1.spl == 0.0  # NE = 3.0 exactly: not < 3
    assert (s2.nav_error, s2.success, s2.oracle_success) == pytest.approx((4.0, 0.0, 0.0))
    # DTW of A,B against A,B,C,D = d(B,C) + d(B,D) = 2 + 4
    assert s2.ndtw == pytest.approx(math.exp(-6 / (4 * 3.0)))
    assert s0.ndtw == pytest.approx(math.exp(-2 / 12)) and s0.sdtw == pytest.approx(s0.ndtw)
    assert summary["success"] == pytest.approx(1 / 3)
    assert summary["oracle_success"] == pytest.approx(2 / 3)
    assert summary["path_length"] == pytest.approx((4 + 13 + 2) / 3)
    assert summary["spl"] == pytest.approx(1 / 3)


def test_exact_path_scores_one(hand_dir: Path) -> None:
    ds = R2RDataset(hand_dir, ("val_seen",), load_features=False)
    res = parse_results(None, _results({f"7_{k}": list("ABCD") for k in range(3)}))
    summary, _ = evaluate(res, ds, "val_seen")
    for key in ("success", "spl", "ndtw", "sdtw", "cls", "oracle_success"):
        assert summary[key] == pytest.approx(1.0), key
    assert summary["nav_error"] == 0.0 and summary["path_length"] == pytest.approx(6.0)


def test_teleport_missing_and_foreign_entries_rejected(hand_dir: Path) -> None:
    ds = R2RDataset(hand_dir, ("val_seen",), load_features=False)
    ok = {"7_0": list("ABCD"), "7_1": list("ABCD"), "7_2": list("ABCD")}
    with pytest.raises(DataError, match="teleporting"):
        evaluate(parse_results(None, _results({**ok, "7_1": list("ACD")})), ds, "val_seen")
    with pytest.raises(DataError, match="1 of 3 instructions .* missing"):
        evaluate(parse_results(None, _results({"7_0": list("AB"), "7_1": list("AB")})), ds, "val_seen")
    with pytest.raises(DataError, match="not in split"):
        evaluate(parse_results(None, _results({**ok, "9_0": list("AB")})), ds, "val_seen")
    with pytest.raises(DataError, match="not at the episode's start"):
        evaluate(parse_results(None, _results({**ok, "7_2": list("BCD")})), ds, "val_seen")
    with pytest.raises(DataError, match="duplicate instr_id"):
        parse_results(None, _results(ok) + _results({"7_0": list("AB")}))


def test_eval_cli_table_json_and_clean_errors(hand_dir: Path, tmp_path: Path) -> None:
    good = tmp_path / "res.json"
    good.write_text(json.dumps(_results({"7_0": list("ABC"), "7_1": list("ABABCDE"), "7_2": list("AB")})))
    out = tmp_path / "scores.json"
    cmd = [sys.executable, "-m", "rcm_core.evaluate_cli", str(good), "--data", str(hand_dir),
           "--split", "val_seen", "--json", str(out)]
    run = subprocess.run(cmd, capture_output=True, text=True, check=True)
    assert "| agent | 3 | 6.33 | 3.00 | 66.7 | 33.3 | 33.3 |" in run.stdout
    assert json.loads(out.read_text())["summary"]["success"] == pytest.approx(1 / 3)
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(_results({"7_0": list("ACD")})))
    run = subprocess.run(cmd[:3] + [str(bad)] + cmd[4:], capture_output=True, text=True)
    assert run.returncode == 1
    assert "Traceback" not in run.stderr and len(run.stderr.strip().splitlines()) == 1
    assert "bad.json" in run.stderr and "missing" in run.stderr
