"""Benchmark of the navigator's dropout against `F.dropout`, in one run: forward + backward of a
`[B, 36, D + 128]` panorama batch and a `[B, 512]` hidden state, at p = 0.5 (one bit per element)
and p = 0.2 (one 16-bit draw per element), fp32 and bf16, one thread. Medians over interleaved
repeats; prints, writes JSON.

    python bench/bench_dropout.py --out bench/out/dropout.json
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import torch
import torch.nn.functional as F
from rcm_core.model import Dropout

# the default world's D + 128, R2R's, and the LSTMs' outputs
SHAPES = {"panorama [64, 36, 768]": (64, 36, 768), "panorama [64, 36, 2176]": (64, 36, 2176),
          "hidden [64, 512]": (64, 512)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("bench/out/dropout.json"))
    ap.add_argument("--repeats", type=int, default=31)
    args = ap.parse_args()
    torch.set_num_threads(1)
    torch.manual_seed(0)
    rows = []
    for p in (0.5, 0.2):
        ours = Dropout(p).train()
        fns = {"Dropout": ours, "F.dropout": lambda x, p=p: F.dropout(x, p, True)}
        for name, shape in SHAPES.items():
            for dtype in (torch.float32, torch.bfloat16):
                x = torch.randn(shape, dtype=dtype, requires_grad=True)
                times: dict[str, list[float]] = {k: [] for k in fns}
                for _ in range(args.repeats):  # interleaved, so drift hits both alike
                    for k, f in fns.items():
                        t = time.perf_counter()
                        f(x).sum().backward()
                        times[k].append(time.perf_counter() - t)
                med = {k: statistics.median(v) * 1e3 for k, v in times.items()}
                rows.append({"p": p, "tensor": name, "dtype": str(dtype).removeprefix("torch."),
                             "ms_dropout": med["Dropout"], "ms_F_dropout": med["F.dropout"],
                             "speedup": med["F.dropout"] / med["Dropout"]})
                r = rows[-1]
                print(f"p {p}  {name:24s} {r['dtype']:8s}  Dropout {r['ms_dropout']:7.2f} ms  "
                      f"F.dropout {r['ms_F_dropout']:7.2f} ms  x{r['speedup']:.1f}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"threads": 1, "repeats": args.repeats, "rows": rows}, indent=1))


if __name__ == "__main__":
    main()
