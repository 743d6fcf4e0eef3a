"""Benchmark the mission simulator: time to simulate + write the `tiny` (median of N runs) and `demo` presets.

    source scripts/env.sh && python bench/bench_simulator.py [--runs 3] [--skip-demo] [--out bench/results/simulator.md]

Writes a Markdown table (hardware, date, per preset: simulate / write / total seconds, pings, points, pings/s,
points/s, DR error) to ``bench/results/simulator.md``.
"""
from __future__ import annotations

import argparse
import datetime as dt
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bathy_lc_ros.sim.mission import simulate_mission, write_mission_bag  # noqa: E402
from bathy_lc_ros.sim.presets import get_preset  # noqa: E402


def _cpu() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _load() -> str:
    try:
        return " ".join(Path("/proc/loadavg").read_text().split()[:3])
    except OSError:
        return "n/a"


def run_once(name: str, seed: int, tmp: Path) -> dict:
    t0 = time.perf_counter()
    m = simulate_mission(get_preset(name), seed)
    t1 = time.perf_counter()
    write_mission_bag(m, tmp / f"{name}_{seed}_{time.monotonic_ns()}", figure=True)
    t2 = time.perf_counter()
    md = m.metadata
    return {"simulate_s": t1 - t0, "terrain_s": md["timing_s"]["terrain"], "write_s": t2 - t1, "total_s": t2 - t0,
            "pings": md["mbes"]["num_pings"], "points": md["mbes"]["num_points"],
            "duration_h": md["survey"]["duration_s"] / 3600, "distance_km": md["survey"]["distance_m"] / 1000,
            "area_km2": md["survey"]["surveyed_area_km2"],
            "dr_final_m": md["dr_drift"]["final_position_error_m"], "dr_max_m": md["dr_drift"]["max_position_error_m"],
            "revisit_offset_m": md["revisit"].get("dr_offset_median_m", float("nan"))}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3, help="runs of tiny (median reported)")
    ap.add_argument("--skip-demo", action="store_true")
    ap.add_argument("--out", default=str(ROOT / "bench" / "results" / "simulator.md"))
    args = ap.parse_args()
    rows = []
    load_before = _load()
    with tempfile.TemporaryDirectory() as td:
        tmp = Path(td)
        tiny = [run_once("tiny", 0, tmp) for _ in range(args.runs)]
        med = {k: statistics.median(r[k] for r in tiny) for k in tiny[0]}
        rows.append(("tiny", f"median of {args.runs}", med))
        if not args.skip_demo:
            rows.append(("demo", "1 run", run_once("demo", 0, tmp)))
    load_after = _load()
    lines = [
        "# Mission simulator benchmark",
        "",
        f"- date: {dt.datetime.now().astimezone().isoformat(timespec='seconds')}",
        f"- host: {platform.node()}, {_cpu()}, {os.cpu_count()} logical CPUs (shared with other jobs), "
        f"python {platform.python_version()}",
        f"- load average before/after: {load_before} / {load_after}",
        "- command: `python bench/bench_simulator.py" + (f" --runs {args.runs}" if args.runs != 3 else "")
        + (" --skip-demo" if args.skip_demo else "") + "`; seed 0; mcap bag + JSON sidecar + PNG",
        "",
        "| preset | runs | simulate [s] | (terrain [s]) | write bag+sidecar+png [s] | total [s] | pings | points "
        "| pings/s (total) | points/s (simulate) | mission [h] | distance [km] | DR final / max err [m] "
        "| revisit DR offset (median) [m] |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, runs, r in rows:
        lines.append(
            f"| {name} | {runs} | {r['simulate_s']:.2f} | {r['terrain_s']:.2f} | {r['write_s']:.2f} | "
            f"{r['total_s']:.2f} | {r['pings']:.0f} | {r['points']:.0f} | {r['pings'] / r['total_s']:.0f} | "
            f"{r['points'] / r['simulate_s']:.0f} | {r['duration_h']:.2f} | {r['distance_km']:.1f} | "
            f"{r['dr_final_m']:.1f} / {r['dr_max_m']:.1f} | {r['revisit_offset_m']:.1f} |")
    lines += ["", "Numbers on a shared 2-core machine vary with the other jobs' load (see the load averages).", ""]
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("\n".join(lines))
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
