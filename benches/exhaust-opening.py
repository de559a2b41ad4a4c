#!/usr/bin/env python3
"""How long an exhaust opening takes against the blowdown, and up to which blowdown it lands.

The scheduler's `ValveTiming` (exhaust_opening_s + exhaust_opening_s_per_n * blowdown, and
max_blowdown_n) comes from this table (docs/engine.md, "Feasibility"); an engine file's
`[valve_timing]` table takes the numbers measured for another build, engine or actuator, and
the script prints such a table at the end.

For each load of the I4 at 1500 rpm (no event infeasible there), and for full load with the
full-load EVO pressure raised (more blowdown than the I4 has, as a degraded earlier EVO or a
bigger valve head would give), it runs `camless sim --cycles 50 --seed 1 --events` and prints,
over the exhaust openings, the blowdown at EVO and the release delay plus the flight
(command to first touch on the open seat) of those that touched (n): mean, p99 and max, and
the failed exhaust transitions. The engine files it writes carry a `[valve_timing]` whose
blowdown ceiling is out of the way (20000 N), so every row opens against its own blowdown.

Usage: benches/exhaust-opening.py [CAMLESS [I4_TOML [PARAMS_TOML]]]
  (default target/release/camless, deploy/config/i4.toml and the nominal actuator; to measure
  an older build, give its binary and its own engine file; PARAMS_TOML is passed as --params)
"""
import csv
import math
import os
import subprocess
import sys
import tempfile

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
BIN = sys.argv[1] if len(sys.argv) > 1 else os.path.join(ROOT, "target/release/camless")
I4 = sys.argv[2] if len(sys.argv) > 2 else os.path.join(ROOT, "deploy/config/i4.toml")
PARAMS = sys.argv[3] if len(sys.argv) > 3 else None
# The scheduler's own release delay: its rule adds it to the opening.
RELEASE_DELAY_MS = 0.2
UNCAPPED = (
    "\n[valve_timing]\ntransition_ms = 3.6\nrelease_delay_ms = 0.2\nexhaust_opening_ms = 3.85\n"
    "exhaust_opening_us_per_n = 13.3\nmax_blowdown_n = 20000.0\n"
)


def engine_file(tmp, full_load_bar):
    text = open(I4).read()
    if full_load_bar is not None:
        text = text.replace("evo_bar_at_full_load = 5.5", f"evo_bar_at_full_load = {full_load_bar}")
    if "beyond_catch" in text:  # a build that knows [valve_timing] (an older one would refuse it)
        text += UNCAPPED
    path = os.path.join(tmp, "engine.toml")
    open(path, "w").write(text)
    return path


def run(tmp, load, full_load_bar=None):
    events = os.path.join(tmp, "events.csv")
    cmd = [BIN] + (["--params", PARAMS] if PARAMS else [])
    cmd += ["sim", "--engine", engine_file(tmp, full_load_bar), "--rpm", "1500"]
    cmd += ["--load", str(load), "--cycles", "50", "--seed", "1", "--events", events]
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
    return force, (t[-1] if t else None), failed


def suggest(rows):
    """A [valve_timing] whose exhaust opening (plus the scheduler's release delay) lies above
    every landing row's longest opening, and whose ceiling is the largest blowdown at which no
    exhaust transition failed, rounded down to 5 N."""
    ok = [(f, m) for f, m, failed in rows if m is not None and failed == 0]
    if len(ok) < 2:
        print("too few rows without failures to suggest a [valve_timing]")
        return
    n = len(ok)
    fm = sum(f for f, _ in ok) / n
    mm = sum(m for _, m in ok) / n
    slope = sum((f - fm) * (m - mm) for f, m in ok) / sum((f - fm) ** 2 for f, _ in ok)
    slope = max(slope, 0.0)
    # Through the highest row above the fit: the line is above every row.
    intercept = max(m - slope * f for f, m in ok) - RELEASE_DELAY_MS
    ceiling = 5.0 * math.floor(max(f for f, _ in ok) / 5.0)
    print("\nan engine file's table for these numbers (transitions and release delay as the defaults):")
    print("[valve_timing]")
    print("transition_ms = 3.6")
    print(f"release_delay_ms = {RELEASE_DELAY_MS}")
    print(f"exhaust_opening_ms = {math.ceil(intercept * 100) / 100:.2f}")
    print(f"exhaust_opening_us_per_n = {math.ceil(slope * 1e4) / 10:.1f}")
    print(f"max_blowdown_n = {ceiling:.1f}")


def main():
    print("exhaust openings of the I4 at 1500 rpm, 50 cycles, seed 1 (release delay + flight, ms)")
    print(f"{'':<26} {'F [N]':>7} {'n':>5} {'mean':>8} {'p99':>8} {'max':>8} {'failed':>7}")
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for load in (0, 0.3, 0.6, 0.8, 1):
            rows.append(run(tmp, load))
        for bar in (5.75, 6, 6.25, 6.5):
            rows.append(run(tmp, 1, bar))
    suggest(rows)


if __name__ == "__main__":
    main()
