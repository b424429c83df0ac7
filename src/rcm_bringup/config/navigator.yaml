# Parameters of the rcm_navigator node (the defaults). Use: --ros-args --params-file navigator.yaml
rcm_navigator:
  ros__parameters:
    # navigator checkpoint; empty = the shipped default trained on the default world
    checkpoint: ''
    # greedy (argmax), sample, or beam (critic-reranked beam search over a map)
    decision_mode: greedy
    # seed for sampling
    seed: 0
    # torch device
    device: cpu
    # CPU threads for torch: one decision of one agent is latency-bound, and the stack's nodes share the machine (2 threads contend: first decisions measured 3-20x slower)
    threads: 1
    # beam mode: R2R data directory of the pre-explored map (connectivity/, splits, features)
    map_data_dir: ''
    # beam mode: the split whose houses the map loads
    map_split: val_unseen
    # beam mode: feature file; empty = the one found in map_data_dir
    map_feature_file: ''
    # beam mode: hypotheses kept per step and finished ones re-ranked
    beam_size: 5
    # beam mode: lambda of lambda log p_critic + (1 - lambda) log pi
    speaker_weight: 0.95
    # beam mode: seconds to wait for the critic's scores before ranking without them
    critic_timeout_s: 5.0
    # refuse an instruction with a smaller share of its words in the vocabulary
    min_known_share: 0.5
