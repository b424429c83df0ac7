"""`rcm_eval`: score a results file (R2R submission format) on a split; prints the table, writes JSON."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from .dataset import R2RDataset
from .errors import DataError
from .metrics import evaluate, format_table, load_results


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="rcm_eval", description=__doc__.splitlines()[0])
    ap.add_argument("results", type=Path, help="JSON list of {instr_id, trajectory}")
    ap.add_argument("--data", type=Path, help="data directory (connectivity/, R2R_<split>.json)")
    ap.add_argument("--connectivity", type=Path, help="connectivity folder, if not <data>/connectivity")
    ap.add_argument("--split-dir", type=Path, help="folder of R2R_<split>.json, if not <data>")
    ap.add_argument("--split", default="val_unseen")
    ap.add_argument("--json", type=Path, help="write the summary and per-episode scores here")
    ap.add_argument("--name", default="agent", help="row name in the table")
    args = ap.parse_args(argv)
    if args.data is None and (args.connectivity is None or args.split_dir is None):
        ap.error("give --data, or both --connectivity and --split-dir")
    try:
        ds = R2RDataset(args.data, (args.split,), connectivity_dir=args.connectivity, split_dir=args.split_dir,
                        load_features=False)
        summary, scores = evaluate(load_results(args.results), ds, args.split, source=args.results)
    except (DataError, OSError) as e:
        print(f"rcm_eval: {e}", file=sys.stderr)
        return 1
    print(format_table({args.name: summary}, title=args.split))
    if args.json:
        args.json.write_text(json.dumps({"split": args.split, "summary": summary,
                                         "episodes": [s.as_dict() for s in scores]}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
