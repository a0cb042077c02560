#!/bin/bash
# Interleaved whole-process timings of the sandpile's pour (2.04 s, steps 0-408 000, frames and
# diagnostics as in the scene) for two checkouts of pdem, on 1 rank.
# Usage: scripts/compare_pour.sh BEFORE_DIR AFTER_DIR [ROUNDS]   (with the venv active)
# Each checkout runs with PYTHONPATH set to it; pause other work on the machine first.
set -u
before=$1; after=$2; rounds=${3:-2}
out=$(mktemp -d)
for r in $(seq 1 "$rounds"); do
  for code in "$before" "$after"; do
    rm -rf "$out/run"
    s=$(date +%s.%N)
    (cd "$code" && PYTHONPATH="$code" python -m pdem run sandpile --set simulation.duration=2.04 \
        --out "$out/run" > "$out/log" 2>&1) || { echo "failed: $code (see $out/log)"; exit 1; }
    e=$(date +%s.%N)
    printf "round %d  %s  %.1f s\n" "$r" "$code" "$(echo "$e - $s" | bc)"
  done
done
