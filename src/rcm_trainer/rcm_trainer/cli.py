"""`rcm_train`: the offline trainer's command line.

    rcm_train pipeline --seeds 0 1 2 --results results     # the paper's tables, plots, findings
    rcm_train critic --save runs/x/critic.pt [--init C]     # stage by stage; --init: fine-tune a speaker
    rcm_train supervised --policy rcm [--critic C] [--init N] --save runs/x/sl.pt   # --critic: speaker augmentation
    rcm_train rl --init runs/x/sl.pt --critic C [--augment] --save runs/x/rl.pt [--set rl.intrinsic=false]
    rcm_train sil --init runs/x/rl.pt --critic C --split train --save runs/x/sil.pt
    rcm_train evaluate --checkpoint runs/x/rl.pt --split val_unseen [--mode greedy|sample|beam --critic C]
    rcm_train language --checkpoint runs/x/rl.pt [--splits val_seen val_unseen]   # does it read the words?
    rcm_train reading --checkpoint runs/x/sl.pt [--split train]        # at which steps does it read?
    rcm_train critic-check --checkpoint runs/x/sl.pt --critic C [--plot roc.png]  # does the critic tell?
    rcm_train progress --out runs/v12 --schedule long      # where a resumable pipeline run stands

Options shared by all: --schedule quick (a 10-minute smoke run) or long (pipeline v12's), --config YAML,
--set stage.key=value (repeatable), --data, --out, --seed, --device. Under `torchrun --nproc_per_node N`
the stages train data-parallel (gloo on CPU, nccl on GPU).
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import shutil
import sys
import time
from pathlib import Path

import numpy as np
from rcm_core.errors import DataError
from rcm_core.metrics import evaluate, format_table, parse_results

from .config import MACHINE_KEYS, load_config
from .lanes import LaneError


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="rcm_train", description="Offline trainer for RCM + SIL.",
                                 formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    sub = ap.add_subparsers(dest="command", required=True)

    def add(name: str, help_: str) -> argparse.ArgumentParser:  # the options every training command shares
        p = sub.add_parser(name, help=help_)
        p.add_argument("--config", type=Path)
        p.add_argument("--schedule", default="default",
                       help="default; quick (a 10-minute smoke run); long (pipeline v12's, 140-160 min a seed)")
        p.add_argument("--set", action="append", default=[], metavar="STAGE.KEY=VALUE")
        p.add_argument("--data")
        p.add_argument("--out")
        p.add_argument("--seed", type=int)
        p.add_argument("--device")
        return p

    p = add("pipeline", "all stages for each seed, then tables, findings and plots")
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--results", type=Path, default=Path("results"),
                   help="tables, plots, and each finished seed's summary (seed<N>/summary.json, taken from "
                        "here when --out has none and the configuration is the same); notes.md here heads tables.md")
    p = add("critic", "pre-train the matching critic")
    p.add_argument("--save", type=Path, required=True)
    p.add_argument("--init", type=Path, help="fine-tune this speaker instead of training one from scratch "
                                             "(e.g. with --set critic.contrast_weight=1)")
    p = add("supervised", "supervised warm start")
    p.add_argument("--policy", choices=("rcm", "seq2seq"), default="rcm")
    p.add_argument("--critic", type=Path, help="critic checkpoint for speaker augmentation")
    p.add_argument("--init", type=Path, help="fine-tune this navigator instead of training one from scratch "
                                             "(its own architecture; --policy is then ignored)")
    p.add_argument("--save", type=Path, required=True)
    for name, help_ in (("rl", "REINFORCE with extrinsic + intrinsic reward"), ("sil", "self-supervised imitation")):
        p = add(name, help_)
        p.add_argument("--init", type=Path, required=True)
        p.add_argument("--critic", type=Path, required=True)
        p.add_argument("--save", type=Path, required=True)
        if name == "sil":
            p.add_argument("--split", default="train")
        else:
            p.add_argument("--augment", action="store_true",
                           help="also train on paths spoken by --critic (augment.*), as the pipeline's RL stages do")
    p = add("evaluate", "evaluate a navigator checkpoint")
    p.add_argument("--checkpoint", type=Path, required=True)
    p.add_argument("--split", default="val_unseen")
    p.add_argument("--mode", choices=("greedy", "sample", "beam"), default="greedy")
    p.add_argument("--critic", type=Path, help="needed for --mode beam")
    p.add_argument("--results-file", type=Path, help="write the trajectories (R2R submission format)")
    p = add("language", "the language-use check of a navigator: own vs another path's instruction, no vision")
    p.add_argument("--checkpoint", type=Path, required=True)
    p.add_argument("--splits", nargs="+", default=["val_seen", "val_unseen"])
    p = add("reading", "per decision along the reference path: p(teacher action) with the own or another path's "
                       "instruction or no vision, and the textual attention's entropy")
    p.add_argument("--checkpoint", type=Path, required=True)
    p.add_argument("--split", default="train")
    p.add_argument("--episodes", type=int, default=512, help="the split's first N episodes (0 = all)")
    p.add_argument("--steps", type=int, default=6)
    p = add("critic-check", "ROC AUC of the critic's R_intr: a navigator's successful vs failed trajectories, "
                            "and whether SIL's pick of sil.samples beats greedy")
    p.add_argument("--checkpoint", type=Path, required=True, help="the navigator whose trajectories are scored")
    p.add_argument("--critic", type=Path, required=True)
    p.add_argument("--split", default="val_unseen")
    p.add_argument("--plot", type=Path, help="write the ROC curve here (PNG)")
    p.add_argument("--prior", type=Path, help="an instruction prior (a speaker trained with critic.blind=true): "
                                              "also the AUC of log p(X | tau) - log p(X) per word")
    p = add("progress", "per seed and stage of a pipeline's --out: iterations done and left (to the cap, to the "
                        "earliest early stop), seconds per iteration (caps from the run's record, or the "
                        "--schedule and --set given)")
    p.add_argument("--json", type=Path, help="also write the report here")
    p = sub.add_parser("export", help="store a checkpoint with float16 weights (what the nodes ship)")
    p.add_argument("--checkpoint", type=Path, required=True)
    p.add_argument("--kind", choices=("navigator", "critic"), required=True)
    p.add_argument("--out", type=Path, required=True)
    return ap


# the keys of `common` every training command takes as flags of their own (--data, --out, ...)
FLAG_KEYS = ("data", "out", "seed", "device")


def _flag_sets(args: argparse.Namespace) -> list[str]:
    """`common.<key>=<value>` for each of FLAG_KEYS given on the command line."""
    return [f"common.{key}={getattr(args, key)}" for key in FLAG_KEYS if getattr(args, key) is not None]


def _config(args: argparse.Namespace):
    return load_config(args.config, list(args.set) + _flag_sets(args), args.schedule)


def _init_distributed() -> None:
    if int(os.environ.get("WORLD_SIZE", "1")) > 1 and _process_group() is None:
        import torch
        import torch.distributed as dist

        backend = "nccl" if torch.cuda.is_available() else "gloo"
        dist.init_process_group(backend)
        if backend == "nccl":
            torch.cuda.set_device(int(os.environ.get("LOCAL_RANK", "0")))


def _process_group():
    """torch.distributed while a process group is up, else None. torch is imported by the commands
    that need it, so `--help` and a bad argument answer without its seconds of import."""
    dist = sys.modules.get("torch.distributed")
    return dist if dist is not None and dist.is_available() and dist.is_initialized() else None


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    # the command as a user types it, whatever launched this process (an entry point, python -m, a path)
    args.argv_text = " ".join(["rcm_train"] + [shlex.quote(a) for a in (sys.argv[1:] if argv is None else argv)])
    try:
        if args.command == "export":
            return export(args.checkpoint, args.kind, args.out)
        cfg = _config(args)
        _init_distributed()
        rc = _run(args, cfg)
        if (dist := _process_group()) is not None:
            dist.barrier()  # no rank tears gloo down while another still finishes its last exchange
        return rc
    except (ValueError, DataError, OSError, LaneError) as e:  # a CheckpointError is a ValueError
        print(f"rcm_train: {e}", file=sys.stderr)
        return 1
    finally:
        if (dist := _process_group()) is not None:
            dist.destroy_process_group()


def _run(args: argparse.Namespace, cfg) -> int:
    from .context import Context

    if args.command == "pipeline":
        return run_pipeline(cfg, args.seeds, args.results, argv_text=args.argv_text)
    if args.command == "progress":
        from .progress import format_progress, run_progress
        report = run_progress(_progress_config(args, cfg), Path(cfg.common.out))
        print(format_progress(report))
        if args.json:
            args.json.write_text(json.dumps(report, indent=1))
        return 0
    ctx = Context.create(cfg)
    check_splits(args, cfg, list(ctx.dataset.splits))
    if args.command == "critic":
        from .critic_stage import pretrain_critic
        critic, info = pretrain_critic(ctx, init=ctx.load_critic(args.init) if args.init else None)
        ctx.save(args.save, "critic", critic, info)
        print(json.dumps(info))
    elif args.command == "supervised":
        from .augment import AUGMENT_CACHE, augmented_episodes
        from .supervised import train_supervised
        extra = (augmented_episodes(ctx, ctx.load_critic(args.critic), cache=ctx.out / AUGMENT_CACHE)
                 if args.critic else [])
        model = ctx.load_navigator(args.init) if args.init else ctx.new_navigator(cross_modal=args.policy == "rcm")
        result = train_supervised(ctx, model, "supervised", extra)
        ctx.save(args.save, "navigator", model, {"best_spl": result.best_score})
        print(json.dumps({"best_spl": result.best_score, "iterations": result.iterations}))
    elif args.command == "rl":
        from .reinforce import train_rl
        model = ctx.load_navigator(args.init)
        critic = ctx.load_critic(args.critic)
        extra = None
        if args.augment:
            from .augment import AUGMENT_CACHE, augmented_episodes
            extra = augmented_episodes(ctx, critic, cache=ctx.out / AUGMENT_CACHE)
        result = train_rl(ctx, model, critic, "rl", extra)
        ctx.save(args.save, "navigator", model, {"best_spl": result.best_score})
        print(json.dumps({"best_spl": result.best_score, "iterations": result.iterations}))
    elif args.command == "sil":
        from .sil import train_sil
        model = ctx.load_navigator(args.init)
        critic = ctx.load_critic(args.critic)
        result, info = train_sil(ctx, model, critic, "sil", args.split)
        ctx.save(args.save, "navigator", model, {"best_spl": result.best_score, **info})
        print(json.dumps({"best_spl": result.best_score, **info}))
    elif args.command == "language":
        from .language_use import language_use, navigator_walker
        walker = navigator_walker(ctx, ctx.load_navigator(args.checkpoint))
        figures = {s: language_use(walker, ctx.dataset, s, ctx.cfg.common.seed) for s in args.splits}
        for s, f in figures.items():
            print(f"{s}: SR own {100 * f['sr_own']:.1f} %, another path's instruction "
                  f"{100 * f['sr_other_path']:.1f} %, no vision {100 * f['sr_no_vision']:.1f} %, names "
                  f"swapped {100 * f['sr_names_swapped']:.1f} %, left/right mirrored "
                  f"{100 * f['sr_turns_mirrored']:.1f} %; paths with one trajectory "
                  f"{100 * f['paths_one_trajectory']:.0f} %")
        print(json.dumps(figures))
    elif args.command == "reading":
        from .reading import format_profile, reading_profile
        if args.episodes < 0 or args.steps < 1:
            raise ValueError("--episodes must be >= 0 and --steps >= 1")
        episodes = ctx.dataset.splits[args.split]
        episodes = episodes[:args.episodes] if args.episodes else episodes
        profile = reading_profile(ctx.load_navigator(args.checkpoint), ctx.vocab, ctx.dataset, episodes,
                                  ctx.cfg.common.max_steps, args.steps, ctx.cfg.common.seed, ctx.precision)
        print(f"{args.split}, {len(episodes)} episodes, teacher-forced:")
        print(format_profile(profile))
        print(json.dumps(profile))
    elif args.command == "critic-check":
        from .critic_check import critic_separation, grounding_gain, sil_selection
        navigator, critic = ctx.load_navigator(args.checkpoint), ctx.load_critic(args.critic)
        prior = ctx.load_critic(args.prior, blind=True) if args.prior else None
        check = critic_separation(ctx, navigator, critic, args.split, prior)
        calibrated = (f"; calibrated by the prior {check['auc_calibrated']:.3f}" if prior is not None else "")
        print(f"{args.split}: ROC AUC of R_intr {check['auc']:.3f} ({check['successes']} successes of "
              f"{check['episodes']}; mean R_intr {check['mean_r_success']:.3f} success, "
              f"{check['mean_r_failure']:.3f} failure); against the house's other trajectories "
              f"{check['auc_contrast']:.3f}{calibrated}; on failures the reference path out-scores the failed one in "
              f"{100 * check['reference_wins']:.1f} % (mean gap {check['reference_gap']:.3f} nats per word)")
        if args.plot:
            from .plots import critic_roc
            critic_roc(check, args.plot)
        sil = sil_selection(ctx, navigator, critic, args.split, ctx.cfg.sil.samples, ctx.cfg.common.seed,
                            temperature=ctx.cfg.sil.temperature)
        print(f"{args.split}: SR greedy {100 * sil['sr_greedy']:.1f} %, one sample {100 * sil['sr_sample']:.1f} %, "
              f"the sample of {sil['samples']} with the best R_intr (SIL's pick) {100 * sil['sr_critic_pick']:.1f} %, "
              f"any of them {100 * sil['sr_oracle']:.1f} %; within-instruction AUC {sil['auc_within']:.3f}; the "
              f"greedy walk's posterior among {sil['listener_candidates']:.1f} distinct paths (a rational listener) "
              f"separates its successes from its failures with AUC {sil['auc_listener']:.3f}")
        mixed = ", ".join(f"{w} {100 * sr:.1f} %" for w, sr in sil["sr_pick_by_speaker_weight"].items())
        print(f"{args.split}: SR of the sample kept by lambda log p_critic + (1 - lambda) log pi, by lambda: {mixed}")
        houses = "; ".join(f"{scan} {100 * h['sr_greedy']:.1f} / {100 * h['sr_critic_pick']:.1f}"
                           for scan, h in sil["by_house"].items())
        print(f"{args.split}: per house, SR greedy / SIL's pick: {houses}")
        grounding = grounding_gain(ctx, critic, args.split)
        words = ", ".join(f"{w} {g:+.2f}" for w, g in grounding["largest"])
        least = ", ".join(f"{w} {g:+.2f}" for w, g in grounding["smallest"])
        by_group = ", ".join(f"{k} {g['mean_gain']:+.3f}" for k, g in grounding["groups"].items())
        print(f"{args.split}: the own path over another house's adds {grounding['mean_gain']:.3f} nats per word "
              f"({by_group}); most to {words}; least to {least}")
        within = grounding_gain(ctx, critic, args.split, partner="same_house")
        by_group = ", ".join(f"{k} {g['mean_gain']:+.3f}" for k, g in within["groups"].items())
        print(f"{args.split}: the own path over another path of the same house adds {within['mean_gain']:.3f} "
              f"nats per word ({by_group})")
        print(json.dumps({**{k: v for k, v in check.items()
                             if k not in ("scores", "success", "results", "calibrated_scores")},
                          "sil_selection": sil, "grounding": grounding, "grounding_same_house": within}))
    elif args.command == "evaluate":
        model = ctx.load_navigator(args.checkpoint)
        if args.mode == "beam":
            from .beam_eval import beam_search
            if args.critic is None:
                raise ValueError("--mode beam needs --critic")
            results = beam_search(ctx, model, ctx.load_critic(args.critic), ctx.dataset.splits[args.split])
        else:
            _, results = ctx.evaluate_navigator(model, args.split, args.mode, episodes=ctx.dataset.splits[args.split])
        summary, _ = evaluate(parse_results(None, results), ctx.dataset, args.split)
        print(format_table({f"{args.checkpoint.name} ({args.mode})": summary}, title=args.split))
        if args.results_file:
            args.results_file.write_text(json.dumps(results))
    return 0


def check_splits(args: argparse.Namespace, cfg, known: list[str]) -> None:
    """Every split the command names exists in the data (those the config names: Context.create)."""
    from .context import require_splits
    named = [("--split", getattr(args, "split", None))] + [("--splits", s) for s in getattr(args, "splits", None) or []]
    require_splits(named, known, cfg.common.data)


def export(path: Path, kind: str, out: Path) -> int:
    """Half-precision copy for shipping (the nodes load it back into float32 modules)."""
    import torch
    from rcm_core.checkpoint import read_checkpoint
    blob = read_checkpoint(path, kind)
    blob["state_dict"] = {k: v.half() if v.is_floating_point() else v for k, v in blob["state_dict"].items()}
    blob["extra"] = {**blob.get("extra", {}), "exported_from": str(path), "dtype": "float16"}
    out.parent.mkdir(parents=True, exist_ok=True)
    torch.save(blob, out)
    print(f"wrote {out} ({out.stat().st_size / 1e6:.1f} MB)")
    return 0


def _progress_config(args: argparse.Namespace, cfg):
    """The configuration `progress` reads the caps from: the run's record unless this invocation gives
    a schedule, a config file or a stage --set (then those, with a note where they differ from it)."""
    from .progress import RUN_CONFIG, config_differences, recorded_run_config

    recorded = recorded_run_config(Path(cfg.common.out), _flag_sets(args))  # this invocation's own flags over it
    if recorded is None:
        return cfg
    if args.schedule == "default" and args.config is None and not args.set:
        print(f"caps from {Path(cfg.common.out) / RUN_CONFIG}")
        return recorded
    differ = config_differences(cfg, recorded, ignore=MACHINE_KEYS)
    if differ:
        print(f"note: the flags given differ from {Path(cfg.common.out) / RUN_CONFIG} in {', '.join(differ)}; "
              "the caps follow the flags")
    return cfg


def run_pipeline(cfg, seeds: list[int], results_dir: Path, argv_text: str = "") -> int:
    from .pipeline import run_seed, selected_iterations, trained_config, world_fingerprint
    from .progress import record_run_config
    from .report import write_tables

    t0 = time.perf_counter()
    base = Path(cfg.common.out)
    record_run_config(base, cfg, argv_text or "rcm_train pipeline")
    world = world_fingerprint(Path(cfg.common.data))
    config, done = trained_config(cfg, world), []
    for seed in seeds:
        run, kept = base / f"seed{seed}", results_dir / f"seed{seed}"
        _take_kept_seed(run, kept, config)
        summary = run_seed(cfg, seed, base, world=world)
        # the early-stopping choices come from the stage logs; a seed taken from its kept summary has
        # no logs here, so it keeps the choices recorded with it
        summary["selected"] = selected_iterations(run) or summary.get("selected", {})
        _keep_seed(summary, run, kept)
        done.append(summary)
    total = time.perf_counter() - t0
    commands = [f"make world  # rcm_world --preset default --out {cfg.common.data}", argv_text or "rcm_train pipeline"]
    report = write_tables(done, results_dir, commands)
    # seeds may be trained in separate sittings and only their summaries kept (results/<run>/seed*/),
    # so the plots come from the first seed whose run directory still holds its models and logs
    drawn = next((s for s in seeds if _has_models(base / f"seed{s}")), None)
    if drawn is None:
        print(f"plots not drawn: no seed's run directory under {base} holds rl_rcm.pt and critic.pt "
              f"(only summaries); the tables are written")
    else:
        run = base / f"seed{drawn}"
        inputs = _plot_inputs(cfg, run, results_dir)
        if _plots_up_to_date(run, results_dir, inputs):
            print(f"plots up to date: seed {drawn}'s models, logs and checks are those they were drawn from "
                  f"(delete {run / PLOTS_RECORD} to draw them again)")
        else:
            written = make_plots(cfg, drawn, base, results_dir)
            (run / PLOTS_RECORD).write_text(json.dumps({"inputs": inputs, "plots": [p.name for p in written]}))
            print(f"plots drawn from seed {drawn}'s models")
    # wall_seconds is this invocation's; a seed taken from its summary.json took no time here, so each
    # seed's own stage seconds (when its stages ran, perhaps in an earlier invocation) come too
    (results_dir / "pipeline_time.json").write_text(json.dumps({
        "seeds": seeds, "plots_seed": drawn, "wall_seconds": total,
        "stage_seconds_per_seed": {str(s["seed"]): sum(s["timings"].values()) for s in done},
        # each seed's own, from its summary: the wall time of the invocation that finished it
        "wall_seconds_per_seed": {str(s["seed"]): s.get("wall_seconds") for s in done}}))
    print((results_dir / "tables.md").read_text())
    print(f"pipeline wall time: {total:.0f} s for {len(seeds)} seeds")
    return 0 if report else 1


# what a finished seed leaves in the results directory (committed), so that seeds run in separate
# sittings, on fresh checkouts without the run directory, are aggregated without training them again
KEPT_FILES = ("summary.json", "critic_check_val_unseen.json")


def _take_kept_seed(run: Path, kept: Path, config: dict) -> None:
    """A seed whose run directory has no summary but whose results directory keeps one trained with
    this configuration is finished: copy its kept files into the run directory, where `run_seed` takes
    it from its summary. Kept with another configuration, or with none recorded, it is trained again.
    A run directory's summary from before configurations were recorded, with the kept one's rows, is
    the same training: the kept files replace it, so that the keeping after the seed does not drop the
    configuration and the early-stopping choices the kept summary records."""
    from .pipeline import read_summary

    if not (kept / "summary.json").exists() or kept.resolve() == run.resolve():
        return
    label = f"[seed {run.name.removeprefix('seed')}]"
    kept_summary = read_summary(kept / "summary.json")
    recorded = kept_summary.get("config")
    if (run / "summary.json").exists():
        ours = read_summary(run / "summary.json")
        if "config" not in ours and recorded == config and ours.get("rows") == kept_summary.get("rows"):
            for name in KEPT_FILES:
                if (kept / name).exists():
                    shutil.copyfile(kept / name, run / name)
            print(f"{label} {run / 'summary.json'} records no configuration; {kept / 'summary.json'} has its rows "
                  f"and this configuration: taken from there")
        return
    if recorded != config:
        why = ("records no configuration" if recorded is None else
               "was trained on another world (its splits' fingerprint differs)"
               if recorded.get("world") != config.get("world") else "was trained with another configuration")
        print(f"{label} {kept / 'summary.json'} {why}: the seed is trained (delete that file to silence this)")
        return
    run.mkdir(parents=True, exist_ok=True)
    for name in KEPT_FILES:
        if (kept / name).exists() and not (run / name).exists():
            shutil.copyfile(kept / name, run / name)
    print(f"{label} kept in {kept} with this configuration: taken from its summary.json")


def _keep_seed(summary: dict, run: Path, kept: Path) -> None:
    """Keep a finished seed's summary (with the configuration `run_seed` recorded in it, if any) and
    its critic check in the results directory."""
    if kept.resolve() == run.resolve():  # --results is --out: the run directory keeps it already
        return
    kept.mkdir(parents=True, exist_ok=True)
    (kept / "summary.json").write_text(json.dumps(summary, indent=1))  # with the choices added here
    for name in KEPT_FILES[1:]:
        if (run / name).exists():
            shutil.copyfile(run / name, kept / name)


def _has_models(run: Path) -> bool:
    return (run / "rl_rcm.pt").exists() and (run / "critic.pt").exists()


# The plots redrawn on every resume of a finished pipeline cost more than its tables: the run directory
# records what they were drawn from and which were drawn, and a resume with the same inputs leaves them.
PLOTS_RECORD = "plots_drawn.json"


def _plot_inputs(cfg, run: Path, results_dir: Path) -> dict:
    """What the plots of `run` in `results_dir` depend on: the files read (size and modification
    time), the configuration, the data and the plotting code. JSON-shaped, as it is recorded."""
    from . import plots

    read = ("rl_rcm.pt", "critic.pt", "critic_check_val_unseen.json")
    files = sorted([*run.glob("*.log.jsonl"), *(run / name for name in read), Path(cfg.common.data) / "stats.json",
                    Path(plots.__file__), Path(__file__)])
    return json.loads(json.dumps({"results": str(results_dir.resolve()), "config": cfg.to_dict(),
                                  "files": {str(f): [f.stat().st_size, f.stat().st_mtime_ns]
                                            for f in files if f.exists()}}))


def _plots_up_to_date(run: Path, results_dir: Path, inputs: dict) -> bool:
    """The record says these inputs drew the plots, and every plot it names is still there."""
    try:
        record = json.loads((run / PLOTS_RECORD).read_text())
        return record["inputs"] == inputs and all((results_dir / name).exists() for name in record["plots"])
    except (OSError, ValueError, KeyError, TypeError):  # absent, unreadable or of another form: draw
        return False


def make_plots(cfg, seed: int, base: Path, results_dir: Path) -> list[Path]:
    """Draws seed `seed`'s plots into `results_dir`; the files written."""
    import copy

    from .context import Context
    from .critic_check import critic_separation
    from .plots import critic_roc, episode_drawings, reward_histogram, training_curves

    run = base / f"seed{seed}"
    cfg = copy.deepcopy(cfg)
    cfg.common.seed, cfg.common.out = seed, str(run)
    ctx = Context.create(cfg)
    written = [training_curves(run, results_dir / "training_curves.png")]
    model, critic = ctx.load_navigator(run / "rl_rcm.pt"), ctx.load_critic(run / "critic.pt")
    # the critic's ROC on the supervised navigator's val_unseen trajectories (the pipeline's critic check)
    checked = run / "critic_check_val_unseen.json"
    if checked.exists():
        written.append(critic_roc(json.loads(checked.read_text()), results_dir / "critic_roc_val_unseen.png"))
    hist = {}
    for split in ("val_seen", "val_unseen"):
        eps = ctx.dataset.splits[split]
        check = critic_separation(ctx, model, critic, split)
        results = check["results"]
        _, scores = evaluate(parse_results(None, results), ctx.dataset, split)
        hist[split] = (np.array(check["scores"]), np.array(check["success"]))
        if split == "val_unseen":
            by_id = {s.instr_id: s.as_dict() for s in scores}
            traj = {r["instr_id"]: [t[0] for t in r["trajectory"]] for r in results}
            ok = [e for e in eps if by_id[e.instr_id]["success"]][:2]
            bad = [e for e in eps if not by_id[e.instr_id]["success"]][:2]
            written.append(episode_drawings(ctx.dataset, ok + bad, traj, by_id, results_dir / "episodes_val_unseen.png",
                                            Path(cfg.common.data) / "scenes"))
    return [*written, reward_histogram(hist, results_dir / "intrinsic_reward_histogram.png")]


if __name__ == "__main__":
    sys.exit(main())
