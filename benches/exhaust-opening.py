#!/usr/bin/env python3
"""How long an exhaust opening takes against the blowdown, and up to which blowdown it lands.

The scheduler's `ValveTiming` (exhaust_opening_s + exhaust_opening_s_per_n * blowdown, and
max_blowdown_n) comes from this table (docs/engine.md, "Feasibility"); an engine file's
`[valve_timing]` table takes the numbers measured for another build or engine.

For each load of the I4 at 1500 rpm (no event infeasible there), and for full load with the
full-load EVO pressure raised (more blowdown than the I4 has, as a degraded earlier EVO or a
bigger valve head would give), it runs `camless sim --cycles 50 --seed 1 --events` and prints,
over the exhaust openings, the blowdown at EVO and the release delay plus the flight
(command to first touch on the open seat) of those that touched (n): mean, p99 and max, and
the failed exhaust transitions.

Usage: benches/exhaust-opening.py [CAMLESS [I4_TOML]]
  (default target/release/camless and deploy/config/i4.toml; to measure an older build, give
  its binary and its own engine file)
"""
import csv
import os
import subprocess
import sys
import tempfile

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
BIN = sys.argv[1] if len(sys.argv) > 1 else os.path.join(ROOT, "target/release/camless")
I4 = sys.argv[2] if len(sys.argv) > 2 else os.path.join(ROOT, "deploy/config/i4.toml")


def run(tmp, load, full_load_bar=None):
    cmd = [BIN, "sim", "--rpm", "1500", "--load", str(load), "--cycles", "50", "--seed", "1"]
    events = os.path.join(tmp, "events.csv")
    cmd += ["--events", events]
    if full_load_bar is not None:
        text = open(I4).read().replace(
            "evo_bar_at_full_load = 5.5", f"evo_bar_at_full_load = {full_load_bar}"
        )
        engine = os.path.join(tmp, "engine.toml")
        open(engine, "w").write(text)
        cmd += ["--engine", engine]
    subprocess.run(cmd, check=True, capture_output=True)
    with open(events) as f:
        rows = list(csv.DictReader(f))
    openings = [r for r in rows if r["kind"] == "open" and ".ex" in r["valve"]]
    exhaust = [r for r in rows if ".ex" in r["valve"]]
    # Openings that never touched the open seat (no catch) have no flight time; they count
    # among the failed.
    t = sorted(
        float(r["release_delay_ms"]) + float(r["transition_ms"])
        for r in openings
        if r["release_delay_ms"] and r["transition_ms"]
    )
    failed = sum(r["failures"] != "none" for r in exhaust)
    label = f"load {load}" if full_load_bar is None else f"full load, {full_load_bar} bar at EVO"
    force = float(openings[0]["gas_force_n"])
    if t:
        p99 = t[max(0, -(-99 * len(t) // 100) - 1)]
        times = f"{sum(t) / len(t):8.3f} {p99:8.3f} {t[-1]:8.3f}"
    else:
        times = f"{'-':>8} {'-':>8} {'-':>8}"
    print(f"{label:<26} {force:7.1f} {len(t):5d} {times} {failed:7d}/{len(exhaust)}", flush=True)

def main():
    print("exhaust openings of the I4 at 1500 rpm, 50 cycles, seed 1 (release delay + flight, ms)")
    print(f"{'':<26} {'F [N]':>7} {'n':>5} {'mean':>8} {'p99':>8} {'max':>8} {'failed':>7}")
    with tempfile.TemporaryDirectory() as tmp:
        for load in (0, 0.3, 0.6, 0.8, 1):
            run(tmp, load)
        for bar in (5.75, 6, 6.25, 6.5):
            run(tmp, 1, bar)


if __name__ == "__main__":
    main()
