"""Tables (markdown + JSON) over seeds, the paper's findings checked against them, and the plots."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .pipeline import ABLATION_ROWS, COMPARISON_ROWS, FINE_TUNED

METRICS = (("path_length", "PL", 1), ("nav_error", "NE", 1), ("oracle_success", "OSR", 100),
           ("success", "SR", 100), ("spl", "SPL", 100), ("ndtw", "nDTW", 100))


def aggregate(seeds: list[dict]) -> dict:
    """{row: {split: {metric: [mean, std, n]}}} over the seeds."""
    out: dict = {}
    for row in seeds[0]["rows"]:
        for split in seeds[0]["rows"][row]:
            vals = {m: [s["rows"][row][split][m] for s in seeds] for m, _, _ in METRICS}
            out.setdefault(row, {})[split] = {m: [float(np.mean(v)), float(np.std(v)), len(v)]
                                              for m, v in vals.items()}
    return out


def _cell(stat: list[float], scale: float) -> str:
    mean, std, n = stat
    return f"{scale * mean:.1f} ± {scale * std:.1f}" if n > 1 else f"{scale * mean:.1f}"


def table(agg: dict, rows: tuple[str, ...], splits: tuple[str, ...]) -> str:
    head = ["model"] + [f"{s} {name}" for s in splits for _, name, _ in METRICS]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for row in rows:
        if row not in agg:
            continue
        cells = [row]
        for s in splits:
            cells += [_cell(agg[row][s][m], scale) if s in agg[row] else "-" for m, _, scale in METRICS]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def language_table(seeds: list[dict]) -> str:
    """Own-instruction SR next to another path's instruction, no vision, the names swapped and the
    turns mirrored, and the share of paths whose instructions give one trajectory (%), mean ± std over
    the seeds that have each figure ('-' where none has: summaries written before it existed)."""
    have = [s for s in seeds if "language" in s]
    if not have:
        return ""
    splits = ("val_seen", "val_unseen")
    names = (("sr_own", "SR own"), ("sr_other_path", "SR other path's instr."), ("sr_no_vision", "SR no vision"),
             ("sr_names_swapped", "SR names swapped"), ("sr_turns_mirrored", "SR turns mirrored"),
             ("paths_one_trajectory", "paths: 1 trajectory"))
    head = ["model"] + [f"{s} {name}" for s in splits for _, name in names]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for row in have[0]["language"]:
        cells = [row]
        for s in splits:
            for key, _ in names:
                vals = [x["language"][row][s][key] for x in have
                        if key in x["language"].get(row, {}).get(s, {})]
                cells.append(_cell([float(np.mean(vals)), float(np.std(vals)), len(vals)], 100) if vals else "-")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


MIN_GAP = 0.01  # a seen/unseen SR gap below one point is no gap to shrink


def findings(agg: dict) -> list[dict]:
    """Each published finding, with the measured numbers, and whether it holds here."""
    def m(row: str, split: str, key: str) -> float:
        return agg[row][split][key][0]

    out = []

    def check(name: str, claim: bool, text: str) -> None:
        out.append({"finding": name, "holds": bool(claim), "measured": text})

    a, b = m("RCM", "val_unseen", "success"), m("- extrinsic reward (pure SL)", "val_unseen", "success")
    check("RCM beats pure SL on unseen SR", a > b, f"val_unseen SR {100 * a:.1f} vs {100 * b:.1f}")
    a, b = m("RCM", "val_unseen", "success"), m("- cross-modal reasoning", "val_unseen", "success")
    check("cross-modal reasoning beats the seq2seq baseline", a > b, f"val_unseen SR {100 * a:.1f} vs {100 * b:.1f}")
    a, b = m("RCM", "val_unseen", "success"), m("- intrinsic reward", "val_unseen", "success")
    check("the intrinsic reward helps on unseen", a > b, f"val_unseen SR {100 * a:.1f} (RCM) vs {100 * b:.1f} "
          "(- intrinsic)")
    pl_a, pl_b = m("RCM + SIL (train)", "test", "path_length"), m("RCM", "test", "path_length")
    spl_a, spl_b = m("RCM + SIL (train)", "test", "spl"), m("RCM", "test", "spl")
    check("SIL (train) shortens PL and raises SPL", pl_a < pl_b and spl_a > spl_b,
          f"test PL {pl_a:.2f} vs {pl_b:.2f} m, SPL {100 * spl_a:.1f} vs {100 * spl_b:.1f}")
    gap_sil = m("RCM + SIL (unseen)", "val_seen", "success") - m("RCM + SIL (unseen)", "val_unseen", "success")
    gap_rcm = m("RCM", "val_seen", "success") - m("RCM", "val_unseen", "success")
    # shrinking needs a gap to begin with; unseen overtaking seen by more than RCM's gap is not shrinking it
    has_gap = gap_rcm >= MIN_GAP
    check("SIL (unseen) shrinks the seen/unseen gap", has_gap and abs(gap_sil) < gap_rcm,
          f"SR gap {100 * gap_sil:.1f} (SIL unseen) vs {100 * gap_rcm:.1f} points (RCM)"
          + ("" if has_gap else "; RCM has no seen/unseen gap to close"))
    a, r, o = m("RCM", "val_unseen", "success"), m("Random", "val_unseen", "success"), 1.0
    check("RCM is well above the random walker and below the oracle on val_unseen", r + 0.05 < a < o,
          f"val_unseen SR: random {100 * r:.1f}, RCM {100 * a:.1f}, oracle 100.0")
    return out


NOTES_FILE = "notes.md"


def critic_perplexity_cell(seed: dict) -> str:
    """The critic stage's validation perplexity, on whichever split `critic.select_split` named
    (its summary key is `<split>_perplexity`); the split is named unless it is val_seen."""
    critic = seed.get("stages", {}).get("critic", {})
    found = [(k.removesuffix("_perplexity"), v) for k, v in critic.items()
             if k.endswith("_perplexity") and isinstance(v, (int, float))]
    if not found:
        return "-"
    split, value = found[0]
    return f"{value:.1f}" + ("" if split == "val_seen" else f" ({split})")


def write_tables(seeds: list[dict], out: Path, commands: list[str]) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    agg = aggregate(seeds)
    found = findings(agg)
    n = len(seeds)
    # what the tables cannot say (a stage copied in, a pause), written once beside them and kept in
    # every regeneration
    notes = (out / NOTES_FILE).read_text().strip() if (out / NOTES_FILE).exists() else ""
    text = [f"# RCM + SIL on the procedural world ({n} seed{'s' if n > 1 else ''}: mean ± std)", "",
            "Commands:", "", "```", *commands, "```", "", *([notes, ""] if notes else []),
            "## Table 2 (ablation): val_seen and val_unseen", "",
            table(agg, ABLATION_ROWS, ("val_seen", "val_unseen")), "",
            "## Table 1 (comparison): test", "", table(agg, COMPARISON_ROWS, ("test",)), "",
            "PL and NE in metres; OSR, SR, SPL, nDTW in %. '+ beam search' reports the path length of every "
            "viewpoint the search expands, as the paper does.", "", "## Findings of the paper, checked here", ""]
    for f in found:
        text.append(f"- {f['finding']}: **{'holds' if f['holds'] else 'does not hold'}** ({f['measured']})")
    lang = language_table(seeds)
    if lang:
        text += ["", "## Language use (greedy, %)", "",
                 "SR with each episode's own instruction, with the instruction of another path from the same house "
                 "(same start, scored against the episode's own goal), and with the visual features zeroed; and the "
                 "share of paths whose instructions all give one trajectory. A navigator that reads its instruction "
                 "is well above the other-path column.", "", lang]
    text += ["", "## Matching critic", "",
             "Validation (val_seen) perplexity of the pre-trained critic, and how well its R_intr separates the "
             "supervised RCM navigator's successful from failed greedy trajectories on val_unseen (ROC AUC; 0.5 = "
             "no better than chance).", "",
             "| | " + " | ".join(f"seed {s['seed']}" for s in seeds) + " |", "|---|" + "---|" * len(seeds)]
    text.append("| val_seen perplexity | " + " | ".join(critic_perplexity_cell(s) for s in seeds) + " |")
    for label, stage, key, fmt in (("ROC AUC of R_intr (val_unseen)", "critic_check", "auc", "{:.3f}"),
                                   ("ROC AUC against the house's other trajectories", "critic_check", "auc_contrast",
                                    "{:.3f}"),
                                   ("failures: the reference path out-scores the failed trajectory", "critic_check",
                                    "reference_wins", "{:.3f}"),
                                   ("mean R_intr, successes", "critic_check", "mean_r_success", "{:.3f}"),
                                   ("mean R_intr, failures", "critic_check", "mean_r_failure", "{:.3f}")):
        values = [s.get("stages", {}).get(stage, {}).get(key) for s in seeds]
        text.append(f"| {label} | " + " | ".join("-" if v is None else fmt.format(v) for v in values) + " |")
    text += ["", "## Model selection of the fine-tuning stages (validation SPL, %)", "",
             "Early stopping keeps the evaluated iteration with the best validation SPL; iteration 0 is the "
             "model the stage started from, so 'it 0' means the stage did not improve on it.", "",
             "| stage | " + " | ".join(f"seed {s['seed']}" for s in seeds) + " |", "|---|" + "---|" * len(seeds)]
    for stage in FINE_TUNED:
        cells = []
        for s in seeds:
            sel = s.get("selected", {}).get(stage)
            start = sel and sel["start_val_spl"]
            cells.append("-" if not sel else f"it {sel['iteration']}: {100 * sel['val_spl']:.1f}"
                         + ("" if start is None else f" (from {100 * start:.1f})"))
        text.append(f"| {stage} | " + " | ".join(cells) + " |")
    text += ["", "## Wall time of each stage (s)", "",
             "A stage resumed from its state file also counts the interrupted run's seconds up to its last "
             "saved evaluation; '-': loaded from a checkpoint written before checkpoints stored stage times. "
             "In lanes (`common.lanes` > 1) stages run side by side, each at its share of the threads, so "
             "the seed's wall time is the last row, not the total.", "",
             "| stage | " + " | ".join(f"seed {s['seed']}" for s in seeds) + " |", "|---|" + "---|" * len(seeds)]
    stages = list(dict.fromkeys(k for s in seeds for k in s["timings"] if not k.startswith("eval ")))

    def cell(v: float | None) -> str:
        return "-" if v is None else f"{v:.0f}"

    for k in stages:
        text.append(f"| {k} | " + " | ".join(cell(s["timings"].get(k)) for s in seeds) + " |")
    evals = [sum(v for k, v in s["timings"].items() if k.startswith("eval ")) for s in seeds]
    text.append("| evaluations | " + " | ".join(cell(v) for v in evals) + " |")
    text.append("| total timed | " + " | ".join(cell(sum(s["timings"].values())) for s in seeds) + " |")
    # in lanes the stages overlap, so their sum is no wall time; a seed's summary records its own
    text.append("| lanes | " + " | ".join(str(s.get("lanes", "-")) for s in seeds) + " |")
    text.append("| wall time of the invocation that finished the seed | "
                + " | ".join(cell(s.get("wall_seconds")) for s in seeds) + " |")
    (out / "tables.md").write_text("\n".join(text) + "\n")
    (out / "tables.json").write_text(json.dumps({"seeds": [s["seed"] for s in seeds], "aggregate": agg,
                                                 "findings": found, "per_seed": seeds,
                                                 "commands": commands}, indent=1))
    return {"aggregate": agg, "findings": found}
