"""Benchmark of the navigator's dropout against `F.dropout`, in one run: forward + backward of a
`[B, 36, D + 128]` panorama batch and a `[B, 512]` hidden state, at p = 0.5 (one bit per element)
and p = 0.2 (one 16-bit draw per element), fp32 and bf16, one thread. With `--data`, also what
the navigator's dropout costs per training step: the supervised and the RL step (batch 64, 2
threads, the default precision) of navigators at p 0.5, at p 0.2, and at p 0.2 through
`F.dropout`, interleaved. Medians over the repeats; prints, writes JSON.

    python bench/bench_dropout.py --data data/default --out bench/out/dropout.json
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


def step_times(data: Path, repeats: int) -> dict:
    """Median seconds of one supervised and one RL step at each navigator dropout setting."""
    import tempfile

    from rcm_trainer.context import Context, batches
    from rcm_trainer.reinforce import rl_loss
    from rcm_trainer.supervised import sl_loss

    from rcm_trainer.config import load_config

    fast = Dropout.forward

    def through_f_dropout(self: Dropout, x: torch.Tensor) -> torch.Tensor:
        return F.dropout(x, self.p, True) if self.training and self.p not in (0.0, 0.5) else fast(self, x)

    setups = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name, p in (("p 0.5", 0.5), ("p 0.2", 0.2), ("p 0.2, F.dropout", 0.2)):
            ctx = Context.create(load_config(None, [f"common.data={data}", f"common.out={tmp}/{len(setups)}",
                                                    "common.progress=false", f"model.dropout={p}", "common.threads=2"]))
            nav, critic = ctx.new_navigator().train(), ctx.new_critic().eval()
            setups[name] = (ctx, ctx.agent(nav), critic, ctx.optimizer(nav, 1e-4, 5e-4),
                            batches(ctx.dataset.splits["train"], 64, ctx.rng("bench")),
                            torch.Generator().manual_seed(0))

        def supervised(ctx, agent, critic, opt, it, gen) -> torch.Tensor:
            return sl_loss(agent, ctx, next(it))

        def rl(ctx, agent, critic, opt, it, gen) -> torch.Tensor:
            return rl_loss(ctx, agent, critic, next(it), gen, ctx.cfg.rl)[0]

        out = {}
        for stage, loss_of in (("supervised", supervised), ("rl", rl)):
            times: dict[str, list[float]] = {k: [] for k in setups}
            for rep in range(repeats + 1):  # the first round warms up
                for name, setup in setups.items():
                    Dropout.forward = through_f_dropout if "F.dropout" in name else fast
                    t = time.perf_counter()
                    loss = loss_of(*setup)
                    setup[3].zero_grad()
                    loss.backward()
                    setup[3].step()
                    if rep:
                        times[name].append(time.perf_counter() - t)
            Dropout.forward = fast
            med = {k: statistics.median(v) * 1e3 for k, v in times.items()}
            out[stage] = {"ms": med, "ratio_to_p05": {k: v / med["p 0.5"] for k, v in med.items()}}
            print(f"{stage} step: " + "  ".join(f"{k} {v:.0f} ms (x{v / med['p 0.5']:.2f})" for k, v in med.items()))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("bench/out/dropout.json"))
    ap.add_argument("--repeats", type=int, default=31)
    ap.add_argument("--data", type=Path, help="a world: also time the training steps at each dropout")
    ap.add_argument("--step-repeats", type=int, default=11)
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
    report = {"threads": 1, "repeats": args.repeats, "rows": rows}
    if args.data:
        report["steps"] = {"threads": 2, "repeats": args.step_repeats, **step_times(args.data, args.step_repeats)}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
