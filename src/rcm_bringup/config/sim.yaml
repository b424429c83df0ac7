# Parameters of the rcm_sim node (the defaults). Use: --ros-args --params-file sim.yaml
rcm_sim:
  ros__parameters:
    # R2R-format data directory; empty = the procedural world (generated once into the cache)
    data_dir: ''
    # procedural preset used when data_dir is empty (default, tiny)
    world_preset: default
    # seed of the procedural world
    world_seed: 0
    # split served in dataset mode
    split: val_unseen
    # feature file (.tsv/.h5); empty = the single file in <data_dir>/img_features
    feature_file: ''
    # actions per episode before a forced stop
    max_steps: 10
    # sequential or shuffled (shuffled: a permutation seeded 0)
    episode_order: sequential
    # episodes to serve in dataset mode (0 = the whole split, times cycles)
    num_episodes: 0
    # dataset mode: serve the split this many times over (soak runs)
    cycles: 1
    # dataset: serve the split; free: start an episode per instruction message
    mode: dataset
    # free mode: scan to start in (empty = the first scan)
    scan: ''
    # free mode: start viewpoint (empty = where the last episode ended)
    start_viewpoint: ''
    # seconds to wait for a move before the episode is timed out as failed
    move_timeout_s: 10.0
    # re-send the current observation when no move came within this many seconds
    republish_s: 1.0
    # seconds to wait for the critic's score before publishing without it
    critic_timeout_s: 3.0
    # seconds to wait for a navigator before an episode starts
    wait_for_navigator_s: 60.0
    # also wait for a critic subscribed to trajectory before an episode starts
    wait_for_critic: false
    # dataset mode: extra subscribers (e.g. a recorder) on observation and cmd_move to wait for before the first episode (later episodes wait for the navigator only)
    observers: 0
    # dataset mode: shut down after the last episode
    exit_when_done: false
    # append one JSON line per episode here: its R2R submission entry, metrics, latencies
    results_file: ''
