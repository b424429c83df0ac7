"""The stage logs (`<out>/<stage>.log.jsonl`): one JSON object per line, appended by the training
stages and read back by model selection, the pipeline summary, `rcm_train progress` and the plots.

One writer and one reader, so every consumer treats an interrupted run the same way. A sitting that
ends while a record is being written leaves a line cut short; the next sitting's first record starts on
a line of its own (`append`), and `read` skips the cut line wherever it is. A log written before that
rule may hold the cut line glued to the next record; `read` keeps the record. Anything else that is not
a JSON object is not a stage log's line: `read` names the file and the line.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

# run_seed's training stages in the order it trains them (each logs to <stage>.log.jsonl), with the config
# section that sizes each; the pipeline test checks these are the stages it trains
PIPELINE_STAGES = (("critic", "critic"), ("sl_rcm", "supervised"), ("sl_seq2seq_aug", "supervised"),
                   ("sl_seq2seq", "supervised"), ("rl_rcm", "rl"), ("rl_no_intrinsic", "rl"), ("rl_seq2seq", "rl"),
                   ("sil_train", "sil"), ("sil_unseen_val", "sil"), ("sil_unseen_test", "sil"))
# the split each SIL stage of the pipeline explores
SIL_STAGE_SPLITS = {"sil_train": "train", "sil_unseen_val": "val_unseen", "sil_unseen_test": "test"}
RECORD_START = '{"time": '  # how every record `append` writes begins


def append(path: Path, record: dict) -> None:
    """Add `record`, stamped with the wall time, as one line; after a cut last line, on a new line."""
    with path.open("a+b") as f:  # reads from where it seeks, writes at the end whatever the position
        if f.seek(0, 2) > 0:
            f.seek(-1, 2)
            if f.read(1) != b"\n":
                f.write(b"\n")
        f.write((json.dumps({"time": time.time(), **record}) + "\n").encode())


def read(path: Path) -> list[dict]:
    """The records of a stage log in file order; [] when it does not exist. A line cut by an interrupted
    run is skipped. Raises ValueError naming the file and line for any other line that is no record."""
    if not path.is_file():
        return []
    out = []
    for n, line in enumerate(path.read_text().splitlines(), 1):
        if not line.strip():
            continue
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:
            rec = _after_cut(line)
        if not isinstance(rec, dict):
            raise ValueError(f"{path}:{n}: not a JSON record")
        if rec:
            out.append(rec)
    return out


def _after_cut(line: str) -> dict | None:
    """{} for a record cut short, the record for a cut one glued to it, None for anything else."""
    if not line.startswith("{"):
        return None
    glued = line.rfind(RECORD_START)
    if glued > 0:
        try:
            rec = json.loads(line[glued:])
        except json.JSONDecodeError:
            return {}
        return rec if isinstance(rec, dict) else None
    return {} if not line.rstrip().endswith("}") else None
