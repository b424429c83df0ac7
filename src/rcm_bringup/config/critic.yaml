# Parameters of the rcm_critic node (the defaults). Use: --ros-args --params-file critic.yaml
rcm_critic:
  ros__parameters:
    # critic checkpoint; empty = the shipped default trained on the default world
    checkpoint: ''
    # torch device
    device: cpu
    # CPU threads for torch: scoring one trajectory is latency-bound, and the stack's nodes share the machine
    threads: 1
    # decline to score an instruction with a smaller share of known words
    min_known_share: 0.5
