#!/bin/bash
# pipeline v16 seed 0 from scratch (no file of v15 or v16 copied): make results' command at one seed,
# timed whole, the cores to itself; compared with results/v16/seed0 (built by resuming v15's files)
cd "$(dirname "$0")/../.."  # the repository root
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST ROS_DOMAIN_ID=93
mkdir -p runs/v16fresh && date +%s > runs/v16fresh/start
/usr/bin/time -f "pipeline %e s" .venv/bin/rcm_train pipeline --data data/default --out runs/v16fresh --seeds 0 --results results/v16fresh \
  --set rl.iterations=600 --set rl.patience=100 --set common.progress=false
date +%s > runs/v16fresh/end
