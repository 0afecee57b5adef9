#!/usr/bin/env bash
# Remakes vlascope_gym/agents/tinyvla/builtin/, the TinyVLA checkpoint that
# `--agent tinyvla` runs (vlascope_gym.agents.tinyvla.builtin_checkpoint()), from nothing:
# the oracle's demonstrations on the built-in scene, then behaviour cloning on the CPU.
# Both steps resume if interrupted: run the script again.
#
#   scripts/train_builtin_tinyvla.sh [DATA]      (DATA default: vlascope_out/tinyvla)
#   WORKERS=2 scripts/train_builtin_tinyvla.sh   (demonstration processes; default 2)
#
# Initial states 0-19 of every task are demonstrated (18-19 held out for validation);
# 20-49 stay unseen, and benchmarks/agent_rates.py --first-init 40 measures on 40-49.
set -euo pipefail
cd "$(dirname "$0")/.."
DATA="${1:-vlascope_out/tinyvla}"
WORKERS="${WORKERS:-2}"
START=$(date +%s)

vlascope demos --tasks 0-9 --init-states 0-19 --workers "$WORKERS" --out "$DATA/demos"
DEMOS_DONE=$(date +%s)
vlascope bc "$DATA/demos" --out "$DATA/checkpoint" --val-init-states 18-19 \
    --epochs 5 --batch-size 32 --lr 1.5e-3 --hidden-size 128 --layers 4 --heads 4 \
    --vision-dim 64 --patch-size 28 --dtype bfloat16
END=$(date +%s)

rm -rf vlascope_gym/agents/tinyvla/builtin
mkdir -p vlascope_gym/agents/tinyvla/builtin
cp "$DATA"/checkpoint/*.json "$DATA"/checkpoint/*.safetensors vlascope_gym/agents/tinyvla/builtin/
du -sh vlascope_gym/agents/tinyvla/builtin
echo "demonstrations $(( (DEMOS_DONE - START) / 60 )) min, training $(( (END - DEMOS_DONE) / 60 )) min"
