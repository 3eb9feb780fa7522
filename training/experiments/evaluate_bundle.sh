#!/usr/bin/env bash
# Measures a bundle the way its README reports it: the real-photo halves (tests/data/real_photos),
# held-out synthetic test sets (seeds never used in training) with close-ups and absent-object
# queries, the zero-shot synonym comparison, and the paper's few-shot experiment (Table III)
# on a style held out of training. Writes Markdown and JSON reports (and per-query hits) into OUT,
# and the paired few-shot rise (queries gained and lost, McNemar p) into OUT/STYLE_few_shot.txt:
# after 16 and 64 samples (queries), and after every query of 16 and of 64 scenes.
#
#   training/experiments/evaluate_bundle.sh BUNDLE OUT [HELD_OUT_STYLE]
#
# FT_ARGS (default "--steps 120 --backbone-lr 2e-4 --replay <300 synthetic scenes of the trained styles,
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
synth ${HELD}_sc16_s3810 --scenes 16 --seed 3810 --styles $HELD --split train
synth ${HELD}_sc64_s3820 --scenes 64 --seed 3820 --styles $HELD --split train
synth replay_s1002 --scenes 300 --seed 1002 --styles $TRAINED --disambiguation 0.5 --split train
synth test_absent_s3900 --scenes 300 --seed 3900 --styles $TRAINED --disambiguation 0.2 --split test --absent 1
synth test_closeup_s3950 --scenes 200 --seed 3950 --styles $TRAINED --disambiguation 0.2 --split test --closeups 1 --absent 0.5
# Exactly 16 and 64 fine-tuning samples, from scenes disjoint from the test scenes.
head -n 16 "$DATA/${HELD}_ft16_s3300/samples.jsonl" > "$DATA/${HELD}_ft16_s3300/s" && mv "$DATA/${HELD}_ft16_s3300/s" "$DATA/${HELD}_ft16_s3300/samples.jsonl"
head -n 64 "$DATA/${HELD}_ft64_s3400/samples.jsonl" > "$DATA/${HELD}_ft64_s3400/s" && mv "$DATA/${HELD}_ft64_s3400/s" "$DATA/${HELD}_ft64_s3400/samples.jsonl"
cd "$ROOT/training"
$PY -m zsg_train eval --bundle "$BUNDLE" --data "$ROOT/tests/data/real_photos/test" --out "$OUT/real_test"
$PY -m zsg_train eval --bundle "$BUNDLE" --data "$ROOT/tests/data/real_photos/val" --out "$OUT/real_val"
$PY -m zsg_train eval --bundle "$BUNDLE" --data "$DATA/test_absent_s3900" --out "$OUT/absent"
$PY -m zsg_train eval --bundle "$BUNDLE" --data "$DATA/test_closeup_s3950" --out "$OUT/closeup"
$PY -m zsg_train eval --bundle "$BUNDLE" --data "$DATA/test_natural_s3000" --out "$OUT/natural"
$PY -m zsg_train eval --bundle "$BUNDLE" --data "$DATA/test_disamb_s3100" --out "$OUT/disambiguation"
$PY -m zsg_train eval --bundle "$BUNDLE" --data "$DATA/${HELD}_test_s3200_n300" --out "$OUT/${HELD}_zero_shot"
[ -n "${SKIP_FEW_SHOT:-}" ] && exit 0  # SKIP_FEW_SHOT=1: the evaluations above, without the fine-tunes
# Fine-tunes on DATA, tests on the held-out style's test scenes, and says the rise paired query by
# query (same test queries before and after: gained, lost, McNemar p) into STYLE_few_shot.txt.
few_shot() {  # NAME DATA LABEL
  rm -rf "$OUT/$1-run" "$OUT/$1-bundle"
  $PY -m zsg_train finetune --bundle "$BUNDLE" --data "$2" --run "$OUT/$1-run" ${FT_ARGS:---steps 120 --backbone-lr 2e-4 --replay $DATA/replay_s1002} --out "$OUT/$1-bundle"
  $PY -m zsg_train eval --bundle "$OUT/$1-bundle" --data "$DATA/${HELD}_test_s3200_n300" --out "$OUT/${HELD}_$1"
  rm -rf "$OUT/$1-run" "$OUT/$1-bundle"
  $PY -m zsg_train compare --label "$3" "$OUT/${HELD}_zero_shot.hits.json" "$OUT/${HELD}_$1.hits.json" >> "$OUT/${HELD}_few_shot.txt"
}
rm -f "$OUT/${HELD}_few_shot.txt"
few_shot after_16_shots "$DATA/${HELD}_ft16_s3300" "after 16 samples:"
few_shot after_64_shots "$DATA/${HELD}_ft64_s3400" "after 64 samples:"
# The same counted in scenes (images) rather than queries: every query of 16 and of 64 scenes.
for n in 16 64; do
  d=$DATA/${HELD}_sc${n}_s$([ $n = 16 ] && echo 3810 || echo 3820)
  few_shot after_${n}_scenes "$d" "after $n scenes ($(wc -l < "$d/samples.jsonl") queries):"
done
cat "$OUT/${HELD}_few_shot.txt"
