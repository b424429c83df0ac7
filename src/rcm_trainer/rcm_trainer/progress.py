"""Where a resumable pipeline run stands: per seed and training stage, read from the run directory alone.

`rcm_train progress --out runs/v12 --schedule long` answers what a sitting that inherits a half-trained
seed needs to know: which stages finished (their checkpoint exists), where the interrupted one stopped
(its log, deduplicated by iteration: a resumed stage logs again the iterations after its last saved
state), the iterations each stage has left (at most to its cap; at least to its early stop if no
evaluation improves from here on), and the seconds per iteration over the stage's last iterations,
evaluations included and pauses left out. It reads logs and file names only, never a model, so it is
quick while the run goes on. The caps come from the configuration the run was started with: the one
`rcm_train pipeline` records in its --out (`RUN_CONFIG`) when no `--schedule`, `--config` or stage
`--set` is given, else the one given (with a note naming the keys where it differs from the record);
SIL (unseen)'s, which `sil.unseen_passes` sizes to its buffer, from the record its exploration logs,
and before it from the size of the split in `common.data`.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

from . import stage_log
from .config import TrainConfig, apply_overrides, check_ranges

RUN_CONFIG = "pipeline_config.json"  # in a pipeline's --out: the configuration and command it was started with

# two records further apart than this are a pause or another sitting, not an iteration's time
PAUSE_S = 120.0
# the rate is the mean over this many last iterations: this machine's, as it runs now
RATE_WINDOW = 200


@dataclass
class Phase:
    """One fit loop of a stage (a stage has one, or more with an anneal or SIL rounds)."""
    name: str
    section: str
    cap: int  # the configured iterations
    patience: int
    scored: bool  # early stopping on a validation score (SIL (unseen) runs its fixed iterations)
    lower_is_better: bool = False
    done: bool = False
    iteration: int = 0  # the last logged
    best: float | None = None
    best_iteration: int = 0
    evaluations_since_best: int = 0
    seconds_per_iteration: float | None = None  # measured on this run's log
    left_at_least: int = 0  # iterations, if no evaluation beats the best from here on
    left_at_most: int = 0  # iterations, to the cap

    @property
    def score_key(self) -> str:
        return "val_perplexity" if self.section == "critic" else "val_spl"


def record_run_config(out: Path, cfg: TrainConfig, command: str) -> None:
    """Write the configuration a pipeline run starts with (every key) and its command line into its
    --out, so `rcm_train progress` knows the caps without being told the flags again. A later
    invocation on the same --out (resuming) writes it again."""
    from .context import write_json_whole  # the pipeline's caller has torch loaded; progress itself never does

    out.mkdir(parents=True, exist_ok=True)
    write_json_whole(out / RUN_CONFIG, {"command": command, "config": cfg.to_dict()}, indent=1)


def recorded_run_config(out: Path, sets: list[str]) -> TrainConfig | None:
    """The configuration recorded in `out` (None when there is none), with `sets` (the machine's and
    paths' keys of this invocation) over it; ValueError naming the file when it is not a record."""
    path = out / RUN_CONFIG
    if not path.is_file():
        return None
    try:
        record = json.loads(path.read_text())
        config = record["config"]
        if not isinstance(config, dict):
            raise TypeError
    except (ValueError, TypeError, KeyError):
        raise ValueError(f"{path}: not a run record (a JSON object with a 'config' object expected)") from None
    return check_ranges(apply_overrides(TrainConfig(), config, sets, source=str(path)))


def config_differences(a: TrainConfig, b: TrainConfig, ignore: tuple[str, ...] = ()) -> list[str]:
    """`stage.key` of every key whose value differs between two configurations (`ignore`: keys of
    `common` left out, such as the paths)."""
    da, db = a.to_dict(), b.to_dict()
    return [f"{stage}.{key}" for stage in da for key in da[stage]
            if not (stage == "common" and key in ignore) and da[stage][key] != db[stage].get(key)]


def stage_phases(cfg: TrainConfig, stage: str, section: str) -> list[Phase]:
    """The fit loops `stage` runs under `cfg`, named as they log (`<stage>_anneal`, `<stage>_round<k>`)."""
    sec = getattr(cfg, section)
    scored = not (section == "sil" and stage != "sil_train")
    cap = sec.stage_iterations(stage) if section == "supervised" else sec.iterations
    first = Phase(stage, section, cap, sec.patience, scored, lower_is_better=section == "critic")
    out = [first]
    if section == "supervised" and sec.anneal_iterations > 0:
        out.append(Phase(f"{stage}_anneal", section, sec.anneal_iterations, sec.patience, True))
    if section == "sil":
        out += [Phase(f"{stage}_round{k}", section, sec.iterations, sec.patience, scored)
                for k in range(2, sec.rounds + 1)]
    return out


def read_fit_log(path: Path) -> list[dict]:
    """The fit records of a stage log, in file order: its iterations, and the evaluation of the start
    (iteration 0, no loss), which competes for the best."""
    return [rec for rec in stage_log.read(path) if isinstance(rec.get("iteration"), int) and (
            "loss" in rec or any(k.startswith("val_") for k in rec))]


def exploration_caps(path: Path) -> dict[int, int]:
    """Round -> the iterations SIL's exploration record says that round fine-tunes for."""
    return {rec["round"]: rec["iterations"] for rec in stage_log.read(path)
            if isinstance(rec.get("round"), int) and isinstance(rec.get("iterations"), int) and "explored" in rec}


def expected_cap(cfg: TrainConfig, stage: str, cap: int) -> int:
    """Before its exploration has logged it, SIL (unseen)'s fit length from the instruction count of
    its split in `common.data` (`cap` where the file cannot tell)."""
    split = stage_log.SIL_STAGE_SPLITS.get(stage, "train")
    path = Path(cfg.common.data) / f"R2R_{split}.json"
    if split == "train" or cfg.sil.unseen_passes <= 0 or not path.is_file():
        return cap
    try:
        items = json.loads(path.read_text())
        available = sum(len(item["instructions"]) for item in items)
    except (ValueError, TypeError, KeyError):
        return cap  # not a split file: the logged cap will tell
    return cfg.sil.fit_iterations(True, cfg.sil.explored(True, available), cfg.common.batch_size)


def measure(phase: Phase, records: list[dict], eval_every: int, finished: bool) -> Phase:
    """Fill `phase` from its log records; `finished`: the stage's checkpoint exists."""
    if records:
        # mean over the last consecutive iterations, so evaluations count and pauses or other sittings do not
        steps = [b["time"] - a["time"] for a, b in zip(records, records[1:])
                 if b["iteration"] == a["iteration"] + 1 and 0 <= b["time"] - a["time"] <= PAUSE_S][-RATE_WINDOW:]
        phase.seconds_per_iteration = sum(steps) / len(steps) if steps else None
    last = {r["iteration"]: r for r in records}  # a resumed loop logs again what followed its saved state
    phase.iteration = max(last, default=0)
    if phase.scored:
        for it in sorted(last):
            val = last[it].get(phase.score_key)
            if val is None:
                continue
            better = phase.best is None or (val < phase.best if phase.lower_is_better else val > phase.best)
            if better:
                phase.best, phase.best_iteration, phase.evaluations_since_best = float(val), it, 0
            else:
                phase.evaluations_since_best += 1
    stopped = phase.scored and phase.evaluations_since_best >= phase.patience
    phase.done = finished or stopped or phase.iteration >= phase.cap
    if not phase.done:
        phase.left_at_most = phase.cap - phase.iteration
        end = phase.cap
        if phase.scored:  # patience evaluations without a gain (the start's counts as one) end it sooner
            end = min(end, phase.best_iteration + phase.patience * eval_every)
        phase.left_at_least = max(end - phase.iteration, 0)
    return phase


def seed_progress(cfg: TrainConfig, run: Path) -> dict:
    """Every stage of one seed's run directory, and the training seconds left (a range) where measured."""
    if (run / "summary.json").exists():
        return {"run": str(run), "finished": True, "phases": []}
    phases: list[Phase] = []
    for stage, section in stage_log.PIPELINE_STAGES:
        finished = (run / f"{stage}.pt").exists()
        logged_caps = exploration_caps(run / f"{stage}.log.jsonl") if section == "sil" else {}
        for k, phase in enumerate(stage_phases(cfg, stage, section), start=1):
            # the split file is read only while the exploration has not logged the round's length
            phase.cap = logged_caps[k] if k in logged_caps else expected_cap(cfg, stage, phase.cap)
            phases.append(measure(phase, read_fit_log(run / f"{phase.name}.log.jsonl"), cfg.common.eval_every,
                                  finished))
    # a phase not measured yet takes the mean rate its config section ran at in this seed
    rates: dict[str, list[float]] = {}
    for p in phases:
        if p.seconds_per_iteration is not None:
            rates.setdefault(p.section, []).append(p.seconds_per_iteration)
    least, most = 0.0, 0.0
    unknown = []
    for p in phases:
        if p.done:
            continue
        rate = p.seconds_per_iteration
        if rate is None and p.section in rates:
            rate = sum(rates[p.section]) / len(rates[p.section])
        if rate is None:
            unknown.append(p.name)
        else:
            least += rate * p.left_at_least
            most += rate * p.left_at_most
    return {"run": str(run), "finished": False, "phases": [asdict(p) for p in phases],
            "seconds_left_at_least": least, "seconds_left_at_most": most, "unmeasured": unknown}


def run_progress(cfg: TrainConfig, out: Path) -> list[dict]:
    """Each `seed<N>` directory under a pipeline's --out, in seed order."""
    if not out.is_dir():
        raise ValueError(f"{out}: no such run directory")
    runs = sorted((p for p in out.glob("seed*") if p.is_dir() and p.name[4:].isdigit()), key=lambda p: int(p.name[4:]))
    if not runs:
        raise ValueError(f"{out}: no seed<N> directories (is it a pipeline's --out?)")
    return [seed_progress(cfg, run) for run in runs]


def _minutes(seconds: float) -> str:
    return f"{seconds / 60:.0f} min"


def format_progress(report: list[dict]) -> str:
    lines = []
    for seed in report:
        if seed["finished"]:
            lines.append(f"{seed['run']}: finished (summary.json)")
            continue
        span = f"{_minutes(seed['seconds_left_at_least'])} to {_minutes(seed['seconds_left_at_most'])}"
        if all(p["done"] for p in seed["phases"]):
            lines.append(f"{seed['run']}: every stage trained; the evaluations and the summary are left")
        else:
            lines.append(f"{seed['run']}: training; {span} of training left"
                         + (f" plus the unmeasured {', '.join(seed['unmeasured'])}" if seed["unmeasured"] else ""))
        for p in seed["phases"]:
            rate = f"{p['seconds_per_iteration']:.2f} s/it" if p["seconds_per_iteration"] is not None else "-"
            best = f"best {p['best']:.4g} at {p['best_iteration']}" if p["best"] is not None else ""
            state = "done" if p["done"] else f"{p['left_at_least']}-{p['left_at_most']} left"
            row = f"  {p['name']:<22} {p['iteration']:>5} / {p['cap']:<5}  {state:<18}  {rate:<11} {best}"
            lines.append(row.rstrip())
    return "\n".join(lines)
