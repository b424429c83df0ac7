# The trainer's defaults (rcm_trainer/config.py); pass a copy with --config and edit it.
common:
  data: data/default
  out: runs/default
  seed: 0
  device: auto
  threads: 2
  lanes: 2
  precision: auto
  batch_size: 64
  max_steps: 10
  min_word_count: 5
  vocabulary: ''
  glove: ''
  eval_every: 50
  select_split: val_unseen
  curve_splits: val_seen
  ema_decay: 0.995
  progress: true
model:
  embedding_dim: 300
  hidden: 512
  history_attention_dim: 256
  text_attention_dim: 512
  visual_attention_dim: 256
  action_dim: 256
  dropout: 0.2
  text_feedback: false
  action_hidden: 0
  drop_orientation: true
  candidate_words: false
  landmark_gate: false
critic:
  iterations: 1000
  lr: 0.0005
  patience: 4
  contrast_weight: 0.0
  negatives: 1
  select: perplexity  # or near_miss_win (contrast fine-tuning)
  select_split: val_seen
  weight_decay: 0.0
  view_context: true
  dropout: 0.2
  env_dropout: 0.0
  blind: false
augment:
  enabled: true
  paths_per_house: 24
  sample: false
supervised:
  iterations: 1500
  lr: 0.0005
  patience: 12
  speaker_follower_iterations: 0
  feedback: teacher
  student_weight: 0.5
  weight_decay: 0.0005
  anneal_iterations: 0
  anneal_factor: 0.1
  anneal_on_original: false
  env_dropout: 0.0
  turn_dropout: 0.0
  turn_dropout_end: -1.0
  open_step_weight: 0.0
  names_contrast: 0.0
  names_contrast_swaps: 0
rl:
  iterations: 200
  lr: 0.0001
  gamma: 0.95
  delta: 2.0
  success_distance: 3.0
  extrinsic: true
  intrinsic: true
  baseline: true
  value_baseline: false
  value_lr: 0.001
  group_size: 1
  normalize: false
  sl_weight: 0.0
  entropy_weight: 0.0
  patience: 4
  weight_decay: 0.0005
sil:
  iterations: 60
  lr: 0.0001
  samples: 10
  explore_split: train
  explore_limit: 384
  unseen_explore_limit: 0
  unseen_passes: 12.0
  speaker_weight: 1.0
  temperature: 1.0
  rounds: 1
  patience: 4
  weight_decay: 0.0005
inference:
  beam_size: 5
  speaker_weight: 0.95
