#!/usr/bin/env bash
# Engine-simulation speed of two builds side by side (BENCHMARKS.md, "Engine simulation"): the
# I4 at 3000 rpm, load 0.6, seed 1, for 20 and 220 cycles, the builds alternated RUNS times. The
# difference of the two is 200 cycles (8 engine-seconds) with the controller designs taken out.
# Usage: benches/sim-speed.sh OLD_BINARY NEW_BINARY [RUNS]   (RUNS default 3)
set -euo pipefail
[ $# -ge 2 ] || { echo "usage: $0 OLD_BINARY NEW_BINARY [RUNS]" >&2; exit 2; }
runs=${3:-3}
wall() { # binary cycles -> wall seconds
  local t0 t1
  t0=$(date +%s.%N)
  "$1" sim --rpm 3000 --load 0.6 --cycles "$2" --seed 1 > /dev/null
  t1=$(date +%s.%N)
  echo "$t1 - $t0" | bc -l
}
declare -A sum
for _ in $(seq 1 "$runs"); do
  for b in 1 2; do
    bin=${!b}
    for c in 20 220; do
      sum[$b,$c]=$(echo "${sum[$b,$c]:-0} + $(wall "$bin" "$c")" | bc -l)
    done
  done
done
for b in 1 2; do
  short=$(echo "${sum[$b,20]} / $runs" | bc -l)
  long=$(echo "${sum[$b,220]} / $runs" | bc -l)
  d=$(echo "$long - $short" | bc -l)
  printf '%-40s 20 cycles %.3f s, 220 cycles %.3f s: 200 cycles in %.3f s, %.2f x real time\n' \
    "${!b}" "$short" "$long" "$d" "$(echo "8 / $d" | bc -l)"
done
