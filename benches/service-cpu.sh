#!/usr/bin/env bash
# Steady-state CPU of `camless up` (BENCHMARKS.md, "Multi-process service"): the utime + stime of
# the launcher's children over 10 s, from 5 s after the scheduler reports every valve ready.
# Usage: benches/service-cpu.sh [path/to/camless]   (default: target/release/camless)
set -euo pipefail
cd "$(dirname "$0")/.."
B=${1:-target/release/camless}
[ -x "$B" ] || { echo "build first: cargo build --release" >&2; exit 1; }
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
tck=$(getconf CLK_TCK)

# Sum of utime + stime [ticks] of the children of $1 whose command line matches $2.
ticks() {
  local s=0 p
  for p in $(pgrep -P "$1"); do
    if tr '\0' ' ' < "/proc/$p/cmdline" 2>/dev/null | grep -qE "$2"; then
      read -ra f < "/proc/$p/stat"
      s=$((s + f[13] + f[14]))
    fi
  done
  echo "$s"
}

# measure LABEL PATTERN... -- ARGS: CPU over 10 s of the children matching each pattern.
measure() {
  local label=$1; shift
  local patterns=()
  while [ "$1" != "--" ]; do patterns+=("$1"); shift; done
  shift
  local prefix="cmlcpu$$x${RANDOM}_"
  "$B" up "$@" --duration 26 --prefix "$prefix" --json > "$work/out.json" 2> "$work/err" &
  local launcher=$!
  for _ in $(seq 1 600); do grep -q "valves ready" "$work/err" 2>/dev/null && break; sleep 0.1; done
  sleep 5
  local before=() after=() k
  for k in "${!patterns[@]}"; do before[$k]=$(ticks "$launcher" "${patterns[$k]}"); done
  sleep 10
  for k in "${!patterns[@]}"; do after[$k]=$(ticks "$launcher" "${patterns[$k]}"); done
  for k in "${!patterns[@]}"; do
    local d=$((after[k] - before[k]))
    printf '%-60s %-22s %6.2f s CPU in 10 s: %5.1f %% of one core\n' "$label" "${patterns[$k]}" \
      "$(echo "$d / $tck" | bc -l)" "$(echo "$d * 10 / $tck" | bc -l)"
  done
  wait "$launcher"
}

measure "camless up --rpm 1500" "camless" -- --rpm 1500
measure "camless up --rpm 6000" "camless" -- --rpm 6000
sed 's/^always = \[\]/always = [2, 3]/' deploy/config/i4.toml > "$work/i4-held.toml"
measure "I4, cylinders 2 and 3 deactivated, 1500 rpm" "valve (c2|c3)" "valve (c1|c4)" " scheduler " \
  -- --engine "$work/i4-held.toml" --rpm 1500
