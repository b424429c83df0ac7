"""The simulator's results file: JSON Lines, one line appended per finished episode, so a run of any
length costs constant time and memory per episode (no rewrite of what was already written).

Each line: {"instr_id", "trajectory" (the R2R submission entry), "episode", "status", "reason", the
metrics, "decision_latency_s" (this episode's decisions: observation published -> move received),
"published" (the simulator's message counters so far)}. `read_results_log` rebuilds the whole run for
the demo, the benchmarks and the tests; `submission` gives what `rcm_eval` reads.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

MAX_LINE_CHARS = 1 << 20  # bound on one line read back (an episode is a few kB)


class ResultsLog:
    """Appends one line per episode to `path` (truncated when the log opens: one file per run)."""

    def __init__(self, path: Path | str) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.path.write_text("")

    def append(self, record: dict) -> None:
        with self.path.open("a") as f:
            f.write(json.dumps(record, allow_nan=True) + "\n")


def read_results_log(path: Path | str) -> dict:
    """{"results": R2R submission entries, "episodes": per-episode metrics and status,
    "decision_latency_s": every decision's latency in order, "published": the last counters}."""
    path = Path(path)
    results, episodes, latencies, published = [], [], [], {}
    with path.open() as f:
        for lineno, line in enumerate(f, 1):
            if len(line) > MAX_LINE_CHARS:
                raise ValueError(f"{path}: line {lineno} is longer than {MAX_LINE_CHARS} characters")
            if not line.strip():
                continue
            try:
                rec = json.loads(line)
            except json.JSONDecodeError as e:
                raise ValueError(f"{path}: line {lineno} is not JSON ({e.msg})") from None
            results.append({"instr_id": rec["instr_id"], "trajectory": rec["trajectory"]})
            latencies.extend(rec.pop("decision_latency_s", []))
            published = rec.pop("published", published)
            episodes.append({k: v for k, v in rec.items() if k != "trajectory"})
    return {"results": results, "episodes": episodes, "decision_latency_s": latencies, "published": published}


def summary_line(episodes: int, sums: dict[str, float], counts: dict[str, int]) -> str:
    """Running means of the metrics over the episodes that have them (for the status topic)."""
    parts = [f"{episodes} episodes"]
    for key in ("success", "spl", "nav_error"):
        if counts.get(key):
            value = sums[key] / counts[key]
            parts.append(f"{key} {100 * value:.1f} %" if key != "nav_error" else f"NE {value:.2f} m")
    return ", ".join(parts)


def add_metrics(sums: dict[str, float], counts: dict[str, int], metrics: dict[str, float]) -> None:
    """Fold one episode's metrics into running sums (NaN = not applicable, skipped)."""
    for key, value in metrics.items():
        if isinstance(value, float) and not math.isnan(value):
            sums[key] = sums.get(key, 0.0) + value
            counts[key] = counts.get(key, 0) + 1
