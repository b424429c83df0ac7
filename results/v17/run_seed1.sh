#!/bin/bash
# pipeline v17 seed 1 from scratch (nothing copied): make results' command at one seed, timed whole,
# the cores to itself
cd "$(dirname "$0")/../.."  # the repository root
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST ROS_DOMAIN_ID=94
mkdir -p runs/v17 && date +%s > runs/v17/start1
/usr/bin/time -f "pipeline %e s" .venv/bin/rcm_train pipeline --data data/default --out runs/v17 --seeds 1 --results results/v17 \
  --set rl.iterations=600 --set rl.patience=100 --set supervised.speaker_follower_iterations=2000 --set common.progress=false
date +%s > runs/v17/end1
