#!/usr/bin/env bash
# Records the golden values of deploy/tests/integration/golden.rs (`cargo test --release
# --workspace --test integration`) with a built `fuzzylight` binary:
#   deploy/tests/golden/record.sh target/release/fuzzylight DATASETS_DIR > deploy/tests/golden/golden.json
# Recorded once at a1d7df2, before the redesign of issue 13; the test checks that every later
# tree reproduces them exactly (log ATT, engine ATT, decisions, state hash). Issue 16 moved
# FuzzyLight's default decoder: its city1/fuzzylight cells and main-job/distributed were
# re-recorded then; the single-shot cells keep a1d7df2's values. main-job/distributed is
# `fuzzylight run --json` (the in-process twin of the main job is city1/fuzzylight/gaussian1).
set -euo pipefail
bin=$1
data=$2
jinan=$data/cityflow/jinan_3_4
hz=$data/cityflow/hangzhou_4_4
cell() { # name, bench args...
  local name=$1; shift
  local out
  out=$("$bin" bench "$@" --json)
  printf '  {"name": "%s", "args": %s, "result": %s}' "$name" \
    "$(python3 -c 'import json,sys; print(json.dumps(sys.argv[1:]))' "$@")" "$out"
}
echo "["
first=1
sep() { if [ $first = 1 ]; then first=0; else echo ","; fi; }
for ds in "jinan1 $jinan/roadnet_3_4.json $jinan/anon_3_4_jinan_real.json" \
          "jinan2 $jinan/roadnet_3_4.json $jinan/anon_3_4_jinan_real_2000.json" \
          "jinan3 $jinan/roadnet_3_4.json $jinan/anon_3_4_jinan_real_2500.json" \
          "hangzhou1 $hz/roadnet_4_4.json $hz/anon_4_4_hangzhou_real.json" \
          "hangzhou2 $hz/roadnet_4_4.json $hz/anon_4_4_hangzhou_real_5816.json"; do
  set -- $ds
  for c in fixed-time max-pressure efficient-mp advanced-mp; do
    sep; cell "$1/$c" --roadnet "$2" --flow "$3" --controller "$c"
  done
done
# The shipped checkpoint on the embedded City1, clean and under Gaussian s = 1: with the
# controllers' default decoder, and with the paper's single-shot one (the decoder before issue
# 16; its cells were recorded at a1d7df2 and must not move).
model=deploy/models/city1-gaussian1
sep; cell "city1/fuzzylight/clean" --controller fuzzylight --model $model
sep; cell "city1/fuzzylight/gaussian1" --controller fuzzylight --model $model --noise gaussian:1
sep; cell "city1/fuzzylight/clean/single-shot" --controller fuzzylight --model $model --fuse 1 --queue-prior off
sep; cell "city1/fuzzylight/gaussian1/single-shot" --controller fuzzylight --model $model --noise gaussian:1 --fuse 1 --queue-prior off
# The rest of the main job's in-process table (fuzzylight run: City1 under gaussian:1).
sep; cell "city1/max-pressure/gaussian1" --controller max-pressure --noise gaussian:1
sep; cell "city1/fixed-time/gaussian1" --controller fixed-time --noise gaussian:1
echo
echo "]"
