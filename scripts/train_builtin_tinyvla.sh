#!/usr/bin/env bash
# Trains the TinyVLA candidate for the package's learned stand-in from nothing: the oracle's
# demonstrations on the built-in scene, then behaviour cloning on the CPU, then its success
# rate in distribution on initial states it never saw. Every step resumes if interrupted:
# run the script again. (No checkpoint ships: this recipe, with the conv featurizer and the
# oracle's waits kept, solved 10 of 10 unseen episodes trained on one task, but its 10-task
# run (27 min of demonstrations, 82 min of training on 2 cores) solved 1 of 100 unseen
# episodes. See the README's "Training TinyVLA by behaviour cloning".)
#
#   scripts/train_builtin_tinyvla.sh [DATA]      (DATA default: vlascope_out/tinyvla)
#   WORKERS=2 scripts/train_builtin_tinyvla.sh   (episode processes; default 2)
#
# Initial states 0-39 of every task are demonstrated by the oracle at gain 15 (its commands
# stay off full scale more often than at its default 40, so the targets vary smoothly with
# the scene); 35-39 are held out for validation, 40-49 stay unseen and the rates are
# measured on them.
set -euo pipefail
cd "$(dirname "$0")/.."
DATA="${1:-vlascope_out/tinyvla}"
WORKERS="${WORKERS:-2}"
START=$(date +%s)

vlascope demos --tasks 0-9 --init-states 0-39 --gain 15 --workers "$WORKERS" --out "$DATA/demos"
DEMOS_DONE=$(date +%s)
vlascope bc "$DATA/demos" --out "$DATA/checkpoint" --val-init-states 35-39 \
    --epochs 6 --batch-size 32 --lr 1.5e-3 --hidden-size 128 --layers 4 --heads 4 \
    --vision-dim 128 --patch-size 28 --featurizer conv --dtype bfloat16
TRAINED=$(date +%s)
python benchmarks/agent_rates.py --agent openvla --checkpoint "$DATA/checkpoint" \
    --tasks 0-9 --inits 10 --first-init 40 --shifted 0 --workers "$WORKERS" \
    --out "$DATA/agent_rates.md"
END=$(date +%s)
echo "demonstrations $(( (DEMOS_DONE - START) / 60 )) min, training $(( (TRAINED - DEMOS_DONE) / 60 )) min, rates $(( (END - TRAINED) / 60 )) min"
