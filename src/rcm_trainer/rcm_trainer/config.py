"""Configuration of the offline trainer: one dataclass per stage, defaults in one place.

Defaults follow the paper (docs/models.md) where it gives a value. Iteration counts are upper
bounds chosen from learning curves on the default world (README, "Training"): each stage evaluates
every `eval_every` iterations and stops after `patience` evaluations without a better score on the
selection split, so the whole pipeline of one seed runs on 2 CPU cores within an hour. A YAML file
(`config/train.yaml`, same keys) and `--set stage.key=value` on the command line override them.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml
from rcm_core.beam_config import BeamConfig
from rcm_core.conventions import DEFAULT_MAX_STEPS, SUCCESS_DISTANCE

from rcm_core import conventions as K


@dataclass
class CommonConfig:
    data: str = "data/default"
    out: str = "runs/default"
    seed: int = 0
    device: str = "auto"  # auto: CUDA when present, else CPU
    threads: int = 2
    # > 1: the pipeline runs that many of a seed's jobs (stages, evaluations) at once, each in a process
    # of its own at threads // lanes threads (rcm_trainer.lanes): two cores do 1.1-1.4x more work as two
    # one-thread processes than as one two-thread one (bench/bench_lanes.py); 1 = all in this process
    lanes: int = 2
    # matmul precision of the forward passes: auto = bf16 where the hardware has native bf16 matmuls
    # (AMX / AVX512-BF16 CPUs, CUDA), else fp32 (measured: bench/bench_train.py; tests/test_fast_path.py)
    precision: str = "auto"
    batch_size: int = 64
    max_steps: int = DEFAULT_MAX_STEPS
    min_word_count: int = 5
    # a checkpoint whose vocabulary every model reads, instead of the training instructions' words seen
    # min_word_count times: fine-tuning or scoring a model on another world's data ('' = build it)
    vocabulary: str = ""
    glove: str = ""  # optional GloVe text file for the navigator's word embedding
    eval_every: int = 50
    select_split: str = "val_unseen"  # early stopping / model selection split
    curve_splits: str = "val_seen"  # also evaluated at each evaluation, for the learning curves only (comma list)
    # > 0: evaluate, select and return the running average of the weights (context.WeightAverage);
    # 0.995 measured against the trained weights in docs/experiments.md ("Weight averaging"); 0 = off
    ema_decay: float = 0.995
    progress: bool = True


@dataclass
class ModelConfig:
    """Sizes of the navigator and the critic (the paper's appendix values)."""

    embedding_dim: int = K.EMBEDDING_DIM
    hidden: int = K.HIDDEN  # language LSTM, trajectory LSTM, critic decoder
    history_attention_dim: int = K.HISTORY_ATTENTION_DIM
    text_attention_dim: int = K.TEXT_ATTENTION_DIM
    visual_attention_dim: int = K.VISUAL_ATTENTION_DIM
    action_dim: int = K.ACTION_DIM
    # the navigator's (the speaker's is critic.dropout): 0.2, not the paper's 0.5, which kept it from
    # fitting the seen houses; pipeline v7 against v6 over 3 seeds raised val_seen SR 5-12 points and
    # val_unseen SR in every row but pure SL's, by less in a fourth draw (README, pipeline v7)
    dropout: float = 0.2
    # the trajectory LSTM also reads the previous textual context (a deviation; rcm_core.model)
    text_feedback: bool = False
    action_hidden: int = 0  # > 0: a tanh layer before W_c (a deviation; rcm_core.model)
    drop_orientation: bool = True  # False: dropout spares the views' orientation features (rcm_core.model)
    candidate_words: bool = False  # True: each candidate's logit adds its match with the words (rcm_core.model)
    landmark_gate: bool = False  # True: the action query also reads c_text weighed by its match in the panorama


@dataclass
class CriticStageConfig:
    # world v4: lr 1e-4 (the paper's) reached val_seen perplexity 5.35 at 2000 iterations, still
    # falling; lr 5e-4 with view_context 4.51 at 1000 and 4.32 at 2000, flat (docs/experiments.md, pipeline v5).
    # 1000 since pipeline v15: at weight decay 0 and dropout 0.2 it reaches 3.90-3.94 on world v5, below the
    # earlier defaults' 4.25 at 2000, in half the time (docs/experiments.md, "Pipeline v15")
    iterations: int = 1000
    lr: float = 5e-4
    patience: int = 4  # evaluations without a better validation perplexity before stopping
    # > 0: also train the reference path to out-score near-miss paths (critic_stage; a deviation)
    contrast_weight: float = 0.0
    negatives: int = 1  # near-miss paths per instruction when contrast_weight > 0
    # what early stopping keeps, measured on select_split: the lowest perplexity, or (near_miss_win) the
    # highest share of instructions whose reference path out-scores a near miss (for contrast
    # fine-tuning, which trades perplexity for that preference)
    select: str = "perplexity"
    # the split whose reference paths and instructions that score is measured on (val_unseen: the split
    # that selects the navigators, for a speaker meant to score walks in unseen houses)
    select_split: str = "val_seen"
    # Adam's L2 term: 0, not the paper's 5e-4, and dropout 0.2, not 0.5 (the navigator's since v7): the
    # speaker then fits better at equal iterations (v33: val_seen perplexity 3.67 against 4.25 at 2000)
    weight_decay: float = 0.0
    view_context: bool = True  # the speaker's decoder also attends over every view (a deviation)
    dropout: float = 0.2  # the speaker's own (model.dropout is the navigator's; the paper's is K.DROPOUT)
    # > 0: also drop the same image channels along each whole training path (env_dropout; a deviation)
    env_dropout: float = 0.0
    # true: train the instruction prior p(X) instead, a speaker that never reads the path
    # (`rcm_train critic-check --prior`; rcm_core.critic)
    blind: bool = False


@dataclass
class AugmentConfig:
    enabled: bool = True
    paths_per_house: int = 24  # extra shortest paths sampled per train house
    sample: bool = False  # greedy speech by default


@dataclass
class SupervisedConfig:
    # without augmentation val_unseen SPL peaked at iteration 400 (28.0 %) of 3000 and the train loss
    # kept falling: early stopping decides; augmentation moves the peak later
    iterations: int = 1500
    # the paper's 1e-4 reached val_unseen SR 20.7 % at iteration 100 and its plateau (~31 %) after
    # 400-700; 5e-4 reached 30.9 % at 100 and 33-35 % from 500 (world v3, measured): a deviation
    lr: float = 5e-4
    # 12 since pipeline v16 (6 before): val_unseen SPL rises to the 1500 cap in every seed on world v5,
    # with flat stretches of 250-300 iterations that 6 took for the peak (v15 seed 2's `sl_rcm` stopped
    # at 1000 keeping 700, 36.8 %; continued, 39.4 % at 1450; docs/experiments.md, "Pipeline v16")
    patience: int = 12
    # > 0: the cap of the pipeline's Speaker-Follower stage (`sl_seq2seq_aug`) instead of `iterations`
    # (0: `iterations`). `make results` sets 2000 since pipeline v17: at 1500 that stage's val_unseen
    # SPL was still rising in two of v16's three seeds, and the hour holds 500 more iterations of one
    # stage, not of all three (docs/experiments.md, "Pipeline v17")
    speaker_follower_iterations: int = 0
    # teacher: follow the shortest path (teacher forcing, as RCM's warm start); sample: follow actions
    # sampled from the policy and learn the teacher's action at each state reached (student forcing,
    # Speaker-Follower / R2R-EnvDrop); mixed: both on each batch, L_teacher + student_weight * L_sample
    feedback: str = "teacher"
    student_weight: float = 0.5  # the student-forcing term's weight under feedback = mixed
    weight_decay: float = 5e-4  # Adam's L2 term (the paper's 5e-4)
    # anneal: when the stage ends (cap or early stopping), go on from its best checkpoint at
    # lr * anneal_factor for up to anneal_iterations more (same evaluation and patience); 0 = off
    anneal_iterations: int = 0
    anneal_factor: float = 0.1
    # true: the anneal trains on the original train split only (Speaker-Follower's fine-tuning after
    # augmented training; anneal_factor 1 keeps the lr); no effect without augmentation
    anneal_on_original: bool = False
    # > 0: each episode's views and candidates lose one set of image channels along its whole path
    # (R2R-EnvDrop's environmental dropout; rcm_core.env_dropout; a deviation)
    env_dropout: float = 0.0
    # > 0: each training episode loses its turn words with this probability, so that the names of rooms
    # and objects must carry it (supervised.py; a deviation)
    turn_dropout: float = 0.0
    # >= 0: turn_dropout becomes a schedule, linear from turn_dropout at the first iteration to this at
    # the last (supervised.py); below 0 (the default): turn_dropout throughout
    turn_dropout_end: float = -1.0
    # > 0: under teacher forcing, the decisions the turn words leave open (turn_choices.py) weigh
    # 1 + this in the loss (supervised.py; a deviation)
    open_step_weight: float = 0.0
    # > 0: under teacher forcing the loss adds this times the names contrast, softplus of minus the
    # log-likelihood ratio of the reference walk under its instruction against the instruction with its
    # names swapped (supervised.py; a deviation)
    names_contrast: float = 0.0
    names_contrast_swaps: int = 0  # > 0: the contrast swaps only this many names, drawn at random; 0 = all

    def stage_iterations(self, stage: str) -> int:
        """The cap of supervised stage `stage`: `speaker_follower_iterations` for the pipeline's
        Speaker-Follower stage (`sl_seq2seq_aug`) when that is > 0, `iterations` for every other."""
        if stage == "sl_seq2seq_aug" and self.speaker_follower_iterations > 0:
            return self.speaker_follower_iterations
        return self.iterations


@dataclass
class RLConfig:
    iterations: int = 200
    # The paper uses 1e-5 over many thousands of iterations; the one-hour budget allows a few hundred,
    # so the default is raised to 1e-4 (a documented deviation; set rl.lr=1e-5 for the published value).
    lr: float = 1e-4
    gamma: float = 0.95
    delta: float = 2.0  # weight of the intrinsic reward
    success_distance: float = SUCCESS_DISTANCE  # r_T = [D(s_T) <= 3 m]
    extrinsic: bool = True
    intrinsic: bool = True
    baseline: bool = True  # subtract the batch mean of A_t per step (variance reduction; documented)
    value_baseline: bool = False  # subtract a learned V(h_t) instead (actor-critic; a deviation, reinforce.py)
    value_lr: float = 1e-3  # Adam's step for V
    # samples per instruction in a batch; > 1 subtracts the mean A_t of the instruction's other samples
    # (a leave-one-out baseline, Kool et al. 2019; a deviation, reinforce.py). 1 = the batch mean
    group_size: int = 1
    normalize: bool = False  # divide A_t by its std over the batch's active steps (off = as published)
    sl_weight: float = 0.0  # mix in the supervised loss (0 = pure REINFORCE as published)
    entropy_weight: float = 0.0
    patience: int = 4
    weight_decay: float = 5e-4  # Adam's L2 term (the paper's 5e-4)


@dataclass
class SILConfig:
    iterations: int = 60
    lr: float = 1e-4  # the paper's 1e-5 raised for the same budget reason as rl.lr
    samples: int = 10  # trajectories sampled per instruction
    explore_split: str = "train"  # "train" = SIL (train); val_unseen / test = SIL (unseen)
    explore_limit: int = 384  # training instructions SIL (train) explores (0 = all)
    unseen_explore_limit: int = 0  # instructions SIL (unseen) explores (0 = all of the split, as the paper)
    # SIL (unseen) fine-tunes for round(passes x explored / batch) iterations (0 = `iterations`): 12 passes
    # are world v4's 60 iterations over 324 instructions and reach the plateau of the curve over 2376
    # (docs/experiments.md, v31); SIL (train) stops early within `iterations`
    unseen_passes: float = 12.0
    # lambda of the kept trajectory's ranking, lambda log p_critic + (1 - lambda) log pi: 1 = the paper
    # (the best R_intr); below 1 a deviation, beam search's re-ranking (sil.py)
    speaker_weight: float = 1.0
    temperature: float = 1.0  # exploration samples from softmax(logits / T): 1 = the policy (the paper)
    # exploration + fine-tuning rounds, the buffer keeping each instruction's best R_intr of any round:
    # 1 = one exploration (the paper as the pipeline ran it); more, a deviation (sil.py)
    rounds: int = 1
    patience: int = 4
    weight_decay: float = 5e-4  # Adam's L2 term (the paper's 5e-4)

    def explored(self, unseen: bool, available: int) -> int:
        """How many of a split's `available` instructions SIL explores (its limit; 0 = all)."""
        limit = self.unseen_explore_limit if unseen else self.explore_limit
        return min(available, limit) if limit else available

    def fit_iterations(self, unseen: bool, explored: int, batch_size: int) -> int:
        """SIL (unseen) imitates its buffer of `explored` walks for `unseen_passes` passes in batches of
        min(`batch_size`, `explored`), so a larger split gets as many looks at each of its walks;
        SIL (train) and `unseen_passes` 0 run `iterations` (SIL (train) stops early within them)."""
        if not unseen or self.unseen_passes <= 0 or explored <= 0:
            return self.iterations
        return max(1, round(self.unseen_passes * explored / max(1, min(batch_size, explored))))


@dataclass
class InferenceConfig:
    # the navigator node's beam mode uses the same defaults (one place: rcm_core.beam_search)
    beam_size: int = BeamConfig.beam_size
    speaker_weight: float = BeamConfig.speaker_weight  # re-ranking: lambda log p_S + (1 - lambda) log p_F


@dataclass
class TrainConfig:
    common: CommonConfig = field(default_factory=CommonConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    critic: CriticStageConfig = field(default_factory=CriticStageConfig)
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    supervised: SupervisedConfig = field(default_factory=SupervisedConfig)
    rl: RLConfig = field(default_factory=RLConfig)
    sil: SILConfig = field(default_factory=SILConfig)
    inference: InferenceConfig = field(default_factory=InferenceConfig)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def _coerce(value: str, like: Any) -> Any:
    if isinstance(like, bool):
        if value.lower() in ("1", "true", "yes", "on"):
            return True
        if value.lower() in ("0", "false", "no", "off"):
            return False
        raise ValueError(f"expected a boolean, got {value!r}")
    return type(like)(value)


def apply_overrides(cfg: TrainConfig, data: dict | None = None, sets: list[str] | None = None,
                    source: str = "--set") -> TrainConfig:
    """Apply a nested dict (from YAML) and `stage.key=value` strings; unknown keys are errors."""
    for stage, values in (data or {}).items():
        if not hasattr(cfg, stage) or not isinstance(values, dict):
            raise ValueError(f"{source}: unknown stage {stage!r}")
        for key, val in values.items():
            section = getattr(cfg, stage)
            if not hasattr(section, key):
                raise ValueError(f"{source}: unknown key {stage}.{key}")
            setattr(section, key, val)
    for item in sets or []:
        name, sep, value = item.partition("=")
        stage, _, key = name.partition(".")
        if not sep or not hasattr(cfg, stage) or not hasattr(getattr(cfg, stage), key):
            raise ValueError(f"{source} {item!r}: expected stage.key=value with a known stage and key")
        section = getattr(cfg, stage)
        try:
            setattr(section, key, _coerce(value, getattr(section, key)))
        except ValueError as e:
            raise ValueError(f"{source} {item!r}: {e}") from None
    return cfg


# the keys of `common` that are the machine's and the paths' settings, which do not change what a seed
# trains (left out of a seed's recorded configuration, and of the comparisons with it)
MACHINE_KEYS = ("data", "out", "seed", "device", "threads", "lanes", "precision", "progress")

# bounds of the sizes a config sets: a batch is held in memory whole, and an episode's tensors grow with its steps
BATCH_SIZE_BOUND = 4096
MAX_STEPS_BOUND = 1000
LANES_BOUND = 16  # common.lanes: each lane is a process holding the world's features
CRITIC_SELECT = ("perplexity", "near_miss_win")  # critic.select: what the critic stage's early stopping keeps


# Named schedules: overrides of the defaults above, applied before --config and --set.
# quick: a smoke run of every stage and table of the pipeline (one seed of the default world within
# 10 minutes on 2 cores, measured in the README); its figures are not results.
# long: pipeline v12's schedule (docs/experiments.md, "Pipeline v12"): the speaker of v11 (weight
# decay 0, dropout 0.2, 3000 iterations) and every supervised stage at weight decay 0, 3000
# iterations, turn dropout 0.5. It lifts val_seen SR from about 50 to 60 and more, and costs 140-160
# minutes a seed on 2 cores, so it is outside the one-hour budget the defaults keep. It ran on world v4
# (`make results-long` writes it), so its SIL (unseen) is v4's: 60 iterations over at most 384 instructions.
SCHEDULES: dict[str, dict[str, dict[str, Any]]] = {
    "default": {},
    "quick": {"common": {"eval_every": 25},
              "critic": {"iterations": 150, "patience": 2},
              "augment": {"paths_per_house": 6},
              "supervised": {"iterations": 150, "patience": 3},
              "rl": {"iterations": 25, "patience": 2},
              "sil": {"iterations": 10, "explore_limit": 96, "unseen_explore_limit": 96, "unseen_passes": 0.0,
                      "patience": 2}},
    "long": {"critic": {"iterations": 3000, "patience": 100, "weight_decay": 0.0, "dropout": 0.2},
             "supervised": {"iterations": 3000, "patience": 100, "weight_decay": 0.0, "turn_dropout": 0.5},
             "rl": {"iterations": 600, "patience": 100},
             "sil": {"unseen_explore_limit": 384, "unseen_passes": 0.0}},  # v12's SIL (unseen), world v4's
}


def load_config(path: Path | None = None, sets: list[str] | None = None, schedule: str = "default") -> TrainConfig:
    if schedule not in SCHEDULES:
        raise ValueError(f"--schedule {schedule!r}: expected one of {', '.join(SCHEDULES)}")
    cfg = apply_overrides(TrainConfig(), SCHEDULES[schedule], source=f"schedule {schedule}")
    data = None
    if path is not None:
        try:
            data = yaml.safe_load(Path(path).read_text()) or {}
        except (OSError, yaml.YAMLError) as e:
            raise ValueError(f"{path}: cannot read the config ({e})") from None
    return check_ranges(apply_overrides(cfg, data, sets, source=str(path) if path else "--set"))


def check_ranges(cfg: TrainConfig) -> TrainConfig:
    """Values that would fail only deep inside a stage fail here, naming the key."""
    if not 1 <= cfg.common.lanes <= LANES_BOUND:
        raise ValueError(f"common.lanes must be in 1..{LANES_BOUND}, got {cfg.common.lanes}")
    if not cfg.sil.temperature > 0:
        raise ValueError(f"sil.temperature must be > 0, got {cfg.sil.temperature}")
    if not 0.0 <= cfg.supervised.turn_dropout <= 1.0:
        raise ValueError(f"supervised.turn_dropout must be in [0, 1], got {cfg.supervised.turn_dropout}")
    if cfg.supervised.turn_dropout_end > 1.0:  # below 0: the schedule is off
        raise ValueError(f"supervised.turn_dropout_end must be in [0, 1] (or below 0: off), "
                         f"got {cfg.supervised.turn_dropout_end}")
    if not 0.0 <= cfg.supervised.open_step_weight <= 100.0:
        raise ValueError(f"supervised.open_step_weight must be in [0, 100], got {cfg.supervised.open_step_weight}")
    if not 0.0 <= cfg.supervised.names_contrast <= 100.0:
        raise ValueError(f"supervised.names_contrast must be in [0, 100], got {cfg.supervised.names_contrast}")
    if not 0 <= cfg.supervised.names_contrast_swaps <= 100:
        raise ValueError(f"supervised.names_contrast_swaps must be in [0, 100], got "
                         f"{cfg.supervised.names_contrast_swaps}")
    if not 0 <= cfg.supervised.speaker_follower_iterations <= 1_000_000:
        raise ValueError(f"supervised.speaker_follower_iterations must be in [0, 1000000] (0 = supervised.iterations), "
                         f"got {cfg.supervised.speaker_follower_iterations}")
    if cfg.critic.select not in CRITIC_SELECT:
        raise ValueError(f"critic.select must be one of {', '.join(CRITIC_SELECT)}, got {cfg.critic.select!r}")
    for key in ("critic", "supervised"):
        p = getattr(cfg, key).env_dropout
        if not 0.0 <= p < 1.0:
            raise ValueError(f"{key}.env_dropout must be in [0, 1), got {p}")
    if not 0.0 <= cfg.sil.unseen_passes <= 1000.0:
        raise ValueError(f"sil.unseen_passes must be in [0, 1000], got {cfg.sil.unseen_passes}")
    if cfg.sil.explore_limit < 0 or cfg.sil.unseen_explore_limit < 0:
        raise ValueError(f"sil.explore_limit and sil.unseen_explore_limit must be >= 0 (0 = all), got "
                         f"{cfg.sil.explore_limit} and {cfg.sil.unseen_explore_limit}")
    if not 1 <= cfg.sil.rounds <= 100:
        raise ValueError(f"sil.rounds must be in 1..100, got {cfg.sil.rounds}")
    if not 0.0 <= cfg.sil.speaker_weight <= 1.0:
        raise ValueError(f"sil.speaker_weight must be in [0, 1], got {cfg.sil.speaker_weight}")
    if not 1 <= cfg.common.batch_size <= BATCH_SIZE_BOUND:
        raise ValueError(f"common.batch_size must be in 1..{BATCH_SIZE_BOUND}, got {cfg.common.batch_size}")
    if not 1 <= cfg.common.max_steps <= MAX_STEPS_BOUND:
        raise ValueError(f"common.max_steps must be in 1..{MAX_STEPS_BOUND}, got {cfg.common.max_steps}")
    if cfg.rl.group_size < 1 or cfg.common.batch_size % cfg.rl.group_size:
        raise ValueError(f"rl.group_size={cfg.rl.group_size} must be >= 1 and divide common.batch_size="
                         f"{cfg.common.batch_size}")
    return cfg
