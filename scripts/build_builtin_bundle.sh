#!/usr/bin/env bash
# Rebuilds vlascope_gym/scoring/builtin/, the bundle that `vlascope demo` ships with
# (scoring.load("builtin")): VLA-Scope trained, with its conformal alarm, on the built-in
# benchmark store (the scripted agent's rollouts under the shift protocol with seed 0, as
# in docs/benchmark/; the demo runs seed-1 episodes, which the bundle never saw). The
# store (1,000 rollouts, committed as docs/benchmark/store/) takes about 2 hours to collect
# on 2 cores and resumes if interrupted: run the script again, or pass the committed store
# as DATA to retrain only. Training chooses the risk predictor's PCA size (or an average of
# two) by leave-one-task-out and folds a Platt recalibration in (about 90 s). The gate also
# admits an episode whose predicted type is language with probability above 0.5 (the OOD
# score weights the instruction by 0.005, so without it a reworded instruction is never
# scored), or any other type with probability above a gate calibrated on the store's
# in-distribution rollouts so that the type gates together admit at most 10 % of those
# (benchmarks/id_false_positives.py --shift all measures both rates on fresh episodes).
#
#   scripts/build_builtin_bundle.sh [DATA]     (DATA default: vlascope_out/benchmark)
#   WORKERS=2 scripts/build_builtin_bundle.sh  (collection processes; default 2)
#
# The camera size must stay the demo's (vlascope_gym/commands/demo.py, CAMERA_SIZE).
set -euo pipefail
cd "$(dirname "$0")/.."
DATA="${1:-vlascope_out/benchmark}"
WORKERS="${WORKERS:-2}"

vlascope collect --agent scripted --tasks 0-9 --id-per-task 30 --ood-per-type 10 \
    --camera-size 256 --seed 0 --workers "$WORKERS" --out "$DATA"
vlascope train "$DATA" --out vlascope_gym/scoring/builtin --alpha 0.1 --select --recalibrate \
    --type-gate language=0.5 --type-gate-fpr 0.1
du -sh vlascope_gym/scoring/builtin
