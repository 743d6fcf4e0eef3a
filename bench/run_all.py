"""Run every benchmark and write bench/results/README.md (the summary table, hardware, date, load).

    source scripts/env.sh && python bench/run_all.py [--quick] [--only pairs,scaling] [--skip paper]

``make bench`` runs exactly ``python bench/run_all.py``. Each benchmark is its own script (run as a subprocess,
so one failing does not stop the others, and peak memory is per script); each writes ``bench/results/<name>.md``
and the ones written for this summary also leave machine-readable numbers in ``out/bench/<name>.json``.
Also the shared helpers of the bench scripts (machine description, weights choice, result files).

Long: the whole-mission runs dominate (tiny + demo, and paper when it fits the time budget). Run it on an
otherwise idle machine: every number is a wall-clock time on shared CPUs, and the load average is recorded.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "bench" / "results"
JSON_DIR = ROOT / "out" / "bench"
DEFAULT_WEIGHTS = ROOT / "bathy_lc_ros" / "data" / "default_weights.safetensors"
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))


# ----------------------------------------------------------------------------------------------- helpers
def lscpu() -> dict[str, str]:
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, timeout=10).stdout
    except (OSError, subprocess.SubprocessError):
        return {}
    return {k.strip(): v.strip() for k, _, v in (ln.partition(":") for ln in out.splitlines()) if v}


def machine_info() -> dict:
    cpu = lscpu()
    try:
        import torch
        torch_v, n_thr = torch.__version__, torch.get_num_threads()
        cuda = torch.cuda.is_available()
        gpu = torch.cuda.get_device_name(0) if cuda else None
    except ImportError:  # pragma: no cover
        torch_v, n_thr, cuda, gpu = None, None, False, None
    mem_kb = 0
    try:
        mem_kb = int(next(ln.split()[1] for ln in Path("/proc/meminfo").read_text().splitlines()
                          if ln.startswith("MemTotal")))
    except (OSError, StopIteration, ValueError):
        pass
    cores = None
    if cpu.get("Core(s) per socket") and cpu.get("Socket(s)"):
        cores = int(cpu["Core(s) per socket"]) * int(cpu["Socket(s)"])
    return {"cpu": cpu.get("Model name") or platform.processor() or platform.machine(),
            "logical_cpus": os.cpu_count(), "cores": cores, "memory_gib": round(mem_kb / 2**20, 1),
            "python": platform.python_version(), "torch": torch_v, "torch_threads_default": n_thr,
            "cuda": cuda, "gpu": gpu, "date": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            "loadavg": [round(x, 2) for x in os.getloadavg()], "cpu_times": cpu_times()}


def cpu_times() -> list[int]:
    """The aggregate `cpu` line of /proc/stat (user nice system idle iowait irq softirq steal ...), in ticks."""
    try:
        return [int(x) for x in Path("/proc/stat").read_text().splitlines()[0].split()[1:]]
    except (OSError, ValueError, IndexError):
        return []


def steal_note(before: list[int]) -> str:
    """Share of CPU time the hypervisor took from this VM since ``before`` (steal makes timings noisy)."""
    now = cpu_times()
    if len(before) < 8 or len(now) < 8 or sum(now) <= sum(before):
        return "CPU steal time: not available"
    d = [a - b for a, b in zip(now, before)]
    return (f"CPU steal time during the run: {100 * d[7] / sum(d):.0f} % (time the hypervisor gave to other VMs; "
            "it slows every stage)")


def gpu_note(info: dict) -> str:
    return f"GPU: {info['gpu']}" if info["cuda"] else "GPU: none on this machine (torch.cuda.is_available() is " \
                                                      "False), GPU rows not measured"


def header_md(title: str, command: str, info: dict, load_before, extra: list[str] = ()) -> str:
    lines = [f"# {title}", "",
             f"- command: `{command}`",
             f"- date: {info['date']}",
             f"- hardware: {info['cpu']}, {info['cores'] or '?'} cores / {info['logical_cpus']} logical CPUs, "
             f"{info['memory_gib']} GiB RAM; python {info['python']}, torch {info['torch']}",
             f"- {gpu_note(info)}",
             f"- load average (1/5/15 min) before / after: {' '.join(map(str, load_before))} / "
             f"{' '.join(f'{x:.2f}' for x in os.getloadavg())}",
             f"- {steal_note(info.get('cpu_times', []))}",
             *[f"- {e}" for e in extra], ""]
    return "\n".join(lines) + "\n"


def choose_weights() -> tuple[Path, str]:
    """The shipped weights if present, else a seeded random-init BathyNet (timings do not depend on the values)."""
    if DEFAULT_WEIGHTS.is_file():
        return DEFAULT_WEIGHTS, f"shipped weights `{DEFAULT_WEIGHTS.relative_to(ROOT)}`"
    import torch

    from bathy_lc_ros.config.learning import ModelConfig
    from bathy_lc_ros.learning.model import BathyNet
    from bathy_lc_ros.learning.weights import save_weights
    path = JSON_DIR / "random_init_seed0.safetensors"
    if not path.is_file():
        torch.manual_seed(0)
        save_weights(BathyNet(ModelConfig()), path, metadata={"note": "random init, seed 0 (benchmarks)"})
    return path, ("seeded random-init BathyNet(ModelConfig()) (torch seed 0): the shipped weights "
                  "`bathy_lc_ros/data/default_weights.safetensors` are absent; timings do not depend on the values, "
                  "closure counts do")


def save_json(name: str, data: dict) -> Path:
    JSON_DIR.mkdir(parents=True, exist_ok=True)
    p = JSON_DIR / f"{name}.json"
    p.write_text(json.dumps(data, indent=1, default=float))
    return p


def load_json(name: str) -> dict | None:
    p = JSON_DIR / f"{name}.json"
    try:
        return json.loads(p.read_text())
    except (OSError, ValueError):
        return None


def write_md(name: str, text: str) -> Path:
    RESULTS.mkdir(parents=True, exist_ok=True)
    p = RESULTS / f"{name}.md"
    p.write_text(text)
    return p


def md_table(header: list[str], rows: list[list]) -> str:
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    out += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(out) + "\n"


def median_time(fn, repeats: int, sync=lambda: None) -> float:
    """Median wall time of ``fn()`` over ``repeats`` calls after one warm-up; ``sync`` waits for a GPU."""
    fn()
    sync()
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        sync()
        ts.append(time.perf_counter() - t)
    return float(np.median(ts))


def fmt_s(x: float | None) -> str:
    if x is None:
        return "-"
    if x >= 100:
        return f"{x:.0f} s"
    if x >= 1:
        return f"{x:.2f} s"
    if x >= 1e-3:
        return f"{x * 1e3:.2f} ms"
    return f"{x * 1e6:.1f} µs"


# ------------------------------------------------------------------------------------------------- runner
BENCHES = [  # name, script, args (full), args (--quick)
    ("pairs", "bench_pairs.py", [], ["--repeats", "3", "--match-repeats", "50"]),
    ("scaling", "bench_scaling.py", [], ["--max-submaps", "1000"]),
    ("training", "bench_training.py", [], ["--repeats", "2", "--batches", "1,2"]),
    ("pipeline", "bench_pipeline.py", [], ["--presets", "tiny", "--repeats", "1"]),
    ("learning", "bench_learning.py", [], ["--repeats", "1"]),
    ("registration", "bench_registration.py", [], ["--pairs", "5"]),
    ("simulator", "bench_simulator.py", [], ["--runs", "1", "--skip-demo"]),
]


def _grab(md: Path, pattern: str) -> str | None:
    try:
        m = re.search(pattern, md.read_text(), re.M)
    except OSError:
        return None
    return m.group(1).strip() if m else None


def summary_rows() -> list[list[str]]:
    rows = []
    pairs, scaling, training, pipe = (load_json(n) for n in ("pairs", "scaling", "training", "pipeline"))
    if pairs:
        e = pairs["embedding"]["threads"]["1"]
        rows.append(["embedding per 8192-point submap, CPU 1 thread (φ / ψ / χ at 512 / total)",
                     f"{fmt_s(e['phi'])} / {fmt_s(e['psi'])} / {fmt_s(e['chi'])} / {fmt_s(e['total'])}", "-",
                     "[pairs.md](pairs.md)"])
        p = pairs["pair"]
        rows.append(["per candidate pair: cached match_features vs network re-run on both clouds",
                     f"{fmt_s(p['cached_s'])} vs {fmt_s(p['rerun_s'])}: **{p['ratio']:.0f}x** cheaper",
                     "≥ 20x", "[pairs.md](pairs.md)"])
    if pipe:
        for r in pipe["missions"]:
            rows.append([f"`process` {r['preset']} ({r['mission_h']:.2f} h mission, {r['submaps']} submaps, "
                         f"{r['closures']} closures)",
                         f"{fmt_s(r['wall_s'])}, real-time factor **{r['rtf']:.0f}x** ({r['rtf_steady']:.0f}x "
                         f"without start-up), peak RSS {r['peak_rss_mb']:.0f} MB", "RTF ≥ 100x",
                         "[pipeline.md](pipeline.md)"])
        if pipe.get("paper_note"):
            rows.append(["`process` paper", pipe["paper_note"], "-", "[pipeline.md](pipeline.md)"])
    if scaling:
        w = scaling["windows"]
        rows.append(["scaling: candidate query + matching per added submap at " +
                     ", ".join(f"{k}" for k in w),
                     " / ".join(fmt_s(v["per_submap_s"]) for v in w.values()) +
                     f" (max/min {scaling['flatness']:.2f} per submap, "
                     f"{scaling.get('flatness_per_candidate', float('nan')):.2f} per candidate)", "flat",
                     "[scaling.md](scaling.md)"])
        rows.append(["memory per submap held by the detector (8192 points + features)",
                     f"{scaling['memory_per_submap_kb']:.0f} KiB", "-", "[scaling.md](scaling.md)"])
    if training:
        for r in training["rows"]:
            if r["batch"] == training["default_batch"]:
                rows.append([f"training step, CPU {r['threads']} thread(s), batch {r['batch']} pairs",
                             f"{fmt_s(r['step_s'])} per step ({fmt_s(r['step_s'] / r['batch'])} per pair)", "-",
                             "[training.md](training.md)"])
    reg = _grab(RESULTS / "registration.md", r"^\| small_gicp GICP \| ([\d.]+) \|")
    if reg:
        rows.append(["GICP (small_gicp) per pair, median", f"{reg} ms", "-", "[registration.md](registration.md)"])
    sim = _grab(RESULTS / "simulator.md", r"^\| tiny \| [^|]+\| ([\d.]+) \|")
    if sim:
        rows.append(["simulate `tiny`", f"{sim} s", "-", "[simulator.md](simulator.md)"])
    return rows


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small sizes (a smoke test of the scripts, not results)")
    ap.add_argument("--only", default="", help="comma-separated subset of: " + ",".join(b[0] for b in BENCHES))
    ap.add_argument("--skip", default="", help="comma-separated benchmarks to skip")
    ap.add_argument("--summary-only", action="store_true",
                    help="run nothing: rewrite README.md from the numbers the last runs left in out/bench/")
    a = ap.parse_args()
    only = {s for s in a.only.split(",") if s}
    skip = {s for s in a.skip.split(",") if s}
    info = machine_info()
    load0 = info["loadavg"]
    status = []
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), *filter(None, [env.get("PYTHONPATH")])])
    last = load_json("run_all_status") if a.summary_only else None
    if last:
        status, load0, a.quick = last["status"], last["load_before"], last["quick"]
        info["date"], info["loadavg"] = last["date"], last["load_before"]
    for name, script, full, quick in BENCHES:
        if a.summary_only or (only and name not in only) or name in skip:
            continue
        cmd = [sys.executable, str(ROOT / "bench" / script), *(quick if a.quick else full)]
        print(f"== {name}: {' '.join(cmd[1:])}", flush=True)
        t0 = time.perf_counter()
        rc = subprocess.run(cmd, cwd=ROOT, env=env).returncode
        dt = time.perf_counter() - t0
        status.append([name, f"`python bench/{script} {' '.join(cmd[2:])}`".replace(" `", "`"),
                       "ok" if rc == 0 else f"FAILED (exit {rc})", f"{dt:.0f} s"])
        print(f"== {name}: exit {rc} after {dt:.0f} s", flush=True)
    command = ("make bench  (= python bench/run_all.py" + (" --quick" if a.quick else "")
               + (f" --only {a.only}" if a.only else "") + (f" --skip {a.skip}" if a.skip else "") + ")")
    if last:
        command = last["command"]
    elif not a.summary_only:
        save_json("run_all_status", {"status": status, "load_before": load0, "quick": a.quick, "date": info["date"],
                                     "command": command})
    text = header_md("Benchmark summary", command, info, load0, ["all numbers: simulated missions (bathy_lc_ros/sim), wall-clock on shared CPUs; "
                                   "medians of repetitions where stated in each file"])
    if a.quick:
        text += "**--quick run: small sizes, a smoke test of the scripts; not results.**\n\n"
    text += "## Summary\n\n" + md_table(["what", "result", "goal", "details"], summary_rows())
    text += "\n## Scripts run\n\n" + md_table(["benchmark", "command", "status", "wall time"], status)
    write_md("README", text)
    print(text)
    return 0 if all(s[2] == "ok" for s in status) else 1


if __name__ == "__main__":
    raise SystemExit(main())
