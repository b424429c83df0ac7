# Parameters of the rcm_navigator node (the defaults). Use: --ros-args --params-file navigator.yaml
rcm_navigator:
  ros__parameters:
    # navigator checkpoint; empty = the shipped default trained on the default world
    checkpoint: ''
    # greedy (argmax) or sample
    decision_mode: greedy
    # seed for sampling
    seed: 0
    # torch device
    device: cpu
