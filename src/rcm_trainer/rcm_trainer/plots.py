"""Plots people expect from a VLN paper: training curves per stage, the histogram of intrinsic rewards
for successful vs failed episodes (the paper's appendix figure), and top-down episode drawings."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from rcm_core.dataset import Episode, R2RDataset  # noqa: E402
from rcm_world.drawing import draw_episode  # noqa: E402

from . import stage_log  # noqa: E402


def critic_roc(check: dict, out: Path) -> Path:
    """ROC curve of R_intr separating a navigator's successful from failed trajectories (critic_check)."""
    from .critic_check import roc_points

    fpr, tpr = roc_points(np.array(check["scores"]), np.array(check["success"]))
    fig, ax = plt.subplots(figsize=(4, 4))
    ax.plot(fpr, tpr, lw=1.5, label=f"AUC {check['auc']:.3f}")
    ax.plot([0, 1], [0, 1], "--", color="grey", lw=0.8)
    ax.set_xlabel("false positive rate (failed paths above the threshold)", fontsize=8)
    ax.set_ylabel("true positive rate (successful paths)", fontsize=8)
    ax.set_title(f"R_intr on {check['split']}: {check['successes']} of {check['episodes']} succeed", fontsize=9)
    ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def training_curves(run_dir: Path, out: Path) -> Path:
    logs = {p.name.split(".")[0]: stage_log.read(p) for p in sorted(run_dir.glob("*.log.jsonl"))}
    stages = [s for s, _ in stage_log.PIPELINE_STAGES if s in logs and any("loss" in r for r in logs[s])]
    fig, axes = plt.subplots(2, len(stages), figsize=(3.2 * len(stages), 5.5), squeeze=False)
    for col, s in enumerate(stages):
        recs = [r for r in logs[s] if "loss" in r]
        axes[0, col].plot([r["iteration"] for r in recs], [r["loss"] for r in recs], lw=0.8)
        axes[0, col].set_title(s, fontsize=9)
        axes[0, col].set_xlabel("iteration", fontsize=8)
        axes[0, col].set_ylabel("loss", fontsize=8)
        key = "val_perplexity" if s == "critic" else "val_spl"
        ev = [r for r in recs if key in r]
        if ev:
            axes[1, col].plot([r["iteration"] for r in ev], [r[key] for r in ev], "o-", ms=3)
        tail = [r for r in logs.get(f"{s}_anneal", []) if key in r]
        if ev and tail:  # the anneal goes on from the first phase's best checkpoint
            start = max(ev, key=lambda r: (r[key], -r["iteration"]))["iteration"]
            axes[1, col].plot([start + r["iteration"] for r in tail], [r[key] for r in tail], "o-", ms=3,
                              label="anneal (lower lr)")
            axes[1, col].legend(fontsize=7)
        label = key.replace("val_", "val ") + ("" if s == "critic" else " (selection split)")
        axes[1, col].set_ylabel(label, fontsize=7)
        axes[1, col].set_xlabel("iteration", fontsize=8)
    # fixed margins in inches: tight_layout measures every tick label of the 2 x stages axes, seconds a plot
    width = fig.get_figwidth()
    fig.subplots_adjust(left=0.55 / width, right=1 - 0.15 / width, bottom=0.09, top=0.95, wspace=0.42, hspace=0.32)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def reward_histogram(scores: dict[str, tuple[np.ndarray, np.ndarray]], out: Path) -> Path:
    """scores: split -> (R_intr per episode, success flags)."""
    fig, axes = plt.subplots(1, len(scores), figsize=(5 * len(scores), 3.6), squeeze=False)
    bins = np.linspace(0, max(0.05, max(float(r.max()) for r, _ in scores.values())), 30)
    for ax, (split, (r, ok)) in zip(axes[0], scores.items()):
        for sel, name, color in ((ok, "success", "tab:blue"), (~ok, "failure", "tab:orange")):
            if sel.any():  # a density of an empty group is 0/0
                ax.hist(r[sel], bins=bins, alpha=0.6, label=f"{name} (n={sel.sum()})", density=True, color=color)
        ax.set_title(f"{split}: intrinsic reward of RCM's episodes")
        ax.set_xlabel("R_intr (length-normalised p(X | tau))")
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def episode_drawings(ds: R2RDataset, episodes: list[Episode], results: dict[str, list[str]], scores: dict[str, dict],
                     out: Path, scenes_dir: Path | None) -> Path:
    fig, axes = plt.subplots(1, len(episodes), figsize=(4.2 * len(episodes), 4.8), squeeze=False)
    for ax, e in zip(axes[0], episodes):
        s = scores[e.instr_id]
        title = f"{e.instr_id}: {'success' if s['success'] else 'failure'}, NE {s['nav_error']:.1f} m"
        draw_episode(ds, e, results[e.instr_id], ax, scenes_dir, title)
    fig.tight_layout()
    fig.savefig(out, dpi=130)
    plt.close(fig)
    return out
