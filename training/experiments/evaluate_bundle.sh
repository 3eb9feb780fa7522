#!/usr/bin/env bash
# Measures a bundle the way its README reports it: held-out synthetic test sets (seeds never used
# in training), the zero-shot synonym comparison, and the paper's few-shot experiment (Table III)
# on a style held out of training. Writes Markdown and JSON reports (and per-query hits) into OUT,
# and the paired few-shot rise (queries gained and lost, McNemar p) into OUT/STYLE_few_shot.txt.
#
#   training/experiments/evaluate_bundle.sh BUNDLE OUT [HELD_OUT_STYLE]
#
# FT_ARGS (default "--steps 60 --backbone-lr 2e-4 --replay <300 synthetic scenes of the trained styles,
# seed 1002>", chosen on a floor validation split, seed 3600)
# are passed to every `finetune`.
set -euo pipefail
BUNDLE=$(realpath "$1"); OUT=$(realpath -m "$2"); HELD=${3:-floor}
ROOT=$(cd "$(dirname "$0")/../.." && pwd)
ZSG=$ROOT/target/release/zsg
PY=${PYTHON:-python}
DATA=${ZSG_DATA:-$HOME/.cache/zsg-serve/data}
TRAINED=desk,kitchen,meeting-room,small-table
mkdir -p "$OUT" "$DATA"
synth() { [ -f "$DATA/$1/samples.jsonl" ] || "$ZSG" synth --out "$DATA/$1" "${@:2}" >/dev/null; }
synth test_natural_s3000 --scenes 340 --seed 3000 --styles $TRAINED --disambiguation 0.2 --split test --synonym-twins 0.3
synth test_disamb_s3100 --scenes 340 --seed 3100 --styles $TRAINED --disambiguation 0.5 --split test
synth ${HELD}_test_s3200_n300 --scenes 300 --seed 3200 --styles $HELD --disambiguation 0.2 --split test
synth ${HELD}_ft16_s3300 --scenes 6 --seed 3300 --styles $HELD --split train
synth ${HELD}_ft64_s3400 --scenes 22 --seed 3400 --styles $HELD --split train
synth replay_s1002 --scenes 300 --seed 1002 --styles $TRAINED --disambiguation 0.5 --split train
# Exactly 16 and 64 fine-tuning samples, from scenes disjoint from the test scenes.
head -n 16 "$DATA/${HELD}_ft16_s3300/samples.jsonl" > "$DATA/${HELD}_ft16_s3300/s" && mv "$DATA/${HELD}_ft16_s3300/s" "$DATA/${HELD}_ft16_s3300/samples.jsonl"
head -n 64 "$DATA/${HELD}_ft64_s3400/samples.jsonl" > "$DATA/${HELD}_ft64_s3400/s" && mv "$DATA/${HELD}_ft64_s3400/s" "$DATA/${HELD}_ft64_s3400/samples.jsonl"
cd "$ROOT/training"
$PY -m zsg_train eval --bundle "$BUNDLE" --data "$DATA/test_natural_s3000" --out "$OUT/natural"
$PY -m zsg_train eval --bundle "$BUNDLE" --data "$DATA/test_disamb_s3100" --out "$OUT/disambiguation"
$PY -m zsg_train eval --bundle "$BUNDLE" --data "$DATA/${HELD}_test_s3200_n300" --out "$OUT/${HELD}_zero_shot"
for n in 16 64; do
  seed=$([ $n = 16 ] && echo 3300 || echo 3400)
  rm -rf "$OUT/ft$n-run"
  $PY -m zsg_train finetune --bundle "$BUNDLE" --data "$DATA/${HELD}_ft${n}_s${seed}" --run "$OUT/ft$n-run" ${FT_ARGS:---steps 60 --backbone-lr 2e-4 --replay $DATA/replay_s1002} --out "$OUT/ft$n-bundle"
  $PY -m zsg_train eval --bundle "$OUT/ft$n-bundle" --data "$DATA/${HELD}_test_s3200_n300" --out "$OUT/${HELD}_after_${n}_shots"
  rm -rf "$OUT/ft$n-run" "$OUT/ft$n-bundle"
done
# The rise, paired query by query (same test queries before and after): gained, lost, McNemar p.
for n in 16 64; do
  $PY -m zsg_train compare --label "after $n samples:" "$OUT/${HELD}_zero_shot.hits.json" "$OUT/${HELD}_after_${n}_shots.hits.json"
done | tee "$OUT/${HELD}_few_shot.txt"
