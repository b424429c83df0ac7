#!/bin/bash
# pipeline v17 seeds 0 and 2 from pipeline v16's files: v17 changes only the Speaker-Follower stage's
# cap (supervised.speaker_follower_iterations 2000; v16 ran it to supervised.iterations, 1500), so
# sl_seq2seq_aug resumes from its loop state at 1500 (model, optimiser and random streams: it trains
# what an uninterrupted stage trains) and the stages that read it (rl_seq2seq, beam search) train
# again; every other stage is v16's. Needs runs/v16/seed0 and seed2 (make results at v16's command).
cd "$(dirname "$0")/../.."  # the repository root
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST ROS_DOMAIN_ID=95
for s in 0 2; do
  mkdir -p runs/v17/seed$s
  cp -a runs/v16/seed$s/. runs/v17/seed$s/  # copies, not links: a resumed stage appends to its log
  rm -f runs/v17/seed$s/{sl_seq2seq_aug.pt,rl_seq2seq.pt,rl_seq2seq.state.pt,rl_seq2seq.log.jsonl,summary.json}
  rm -f runs/v17/seed$s/*.eval.json
done
# the two continuations side by side, one thread each
for s in 0 2; do .venv/bin/python results/v17/continue_sf.py $s > runs/v17/continue_sf$s.log 2>&1 & done
wait
# make results' command (seed 1 is taken from its summary when results/v17/run_seed1.sh has run)
/usr/bin/time -f "pipeline %e s" .venv/bin/rcm_train pipeline --data data/default --out runs/v17 --seeds 0 1 2 --results results/v17 \
  --set rl.iterations=600 --set rl.patience=100 --set supervised.speaker_follower_iterations=2000 --set common.progress=false
