"""Run every benchmark and collect one report: ``results/benchmarks.{json,md}``.

Usage::

    python benchmarks/run_all.py            # full sizes (tens of minutes)
    python benchmarks/run_all.py --quick    # small sizes, a few minutes
    python benchmarks/run_all.py --only mcf hausdorff deviation
    python benchmarks/run_all.py --collect  # merge the results already there

Each benchmark runs as its own process (``bench_mcf.py``,
``bench_hausdorff.py``, ``bench_extraction.py``, ``bench_e2e.py``,
``bench_deviation.py``, ``bench_refinement.py``) and
writes ``results/<name>.{json,md}``; this script then merges the JSON files
into ``results/benchmarks.json`` and the Markdown tables, under the machine
they ran on and the load average seen before and after each, into
``results/benchmarks.md``. The machine is shared: comparisons inside a table
are side by side in one run (ratios), absolute seconds move with the load.
Never run in CI.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from _common import RESULTS, machine  # noqa: E402

#: name -> (script, title, results stem)
BENCHES = {
    "mcf": ("bench_mcf.py", "Exact transport (MCF): pcsel sparse vs ot.emd vs linear_sum_assignment", "mcf"),
    "hausdorff": ("bench_hausdorff.py", "Hausdorff distance", "hausdorff"),
    "extraction": ("bench_extraction.py", "Isosurface extraction, 32 levels", "extraction"),
    "e2e": ("bench_e2e.py", "End to end (`pcsel.select`, cold, no cache)", "e2e"),
    "deviation": ("bench_deviation.py", "Deviation measure: surface vs samples (floor, time, kept, end to end)",
                  "deviation"),
    "refinement": ("bench_refinement.py", "Refinement schemes: greedy, split, optimal (bounded and exact)",
                   "refinement"),
}


def run_one(name: str, quick: bool, extra: list[str]) -> dict:
    script, title, stem = BENCHES[name]
    cmd = [sys.executable, str(HERE / script)] + (["--quick"] if quick else []) + extra
    load0 = os.getloadavg()
    t = time.perf_counter()
    proc = subprocess.run(cmd, cwd=HERE.parent, text=True, capture_output=True,
                          env={**os.environ, "PYTHONPATH": str(HERE.parent)})
    wall = time.perf_counter() - t
    entry = {"name": name, "title": title, "command": " ".join(cmd[1:]), "wall_s": round(wall, 1),
             "load_before": [round(x, 2) for x in load0],
             "load_after": [round(x, 2) for x in os.getloadavg()], "returncode": proc.returncode}
    if proc.returncode != 0:
        entry["error"] = (proc.stderr.strip().splitlines() or ["failed"])[-1]
        print(f"{name}: FAILED: {entry['error']}", flush=True)
        return entry
    jpath, mpath = RESULTS / f"{stem}.json", RESULTS / f"{stem}.md"
    entry["results"] = json.loads(jpath.read_text()) if jpath.exists() else None
    entry["table"] = mpath.read_text().strip() if mpath.exists() else ""
    print(f"{name}: done in {wall:.0f} s", flush=True)
    return entry


def collect_one(name: str) -> dict:
    """An entry for results already on disk (``--collect``), without running anything."""
    script, title, stem = BENCHES[name]
    jpath, mpath = RESULTS / f"{stem}.json", RESULTS / f"{stem}.md"
    if not jpath.exists():
        return {"name": name, "title": title, "command": f"benchmarks/{script}", "wall_s": None,
                "load_before": [None], "load_after": [None], "returncode": 1, "error": "no results yet"}
    stamp = time.strftime("%Y-%m-%d %H:%M", time.localtime(jpath.stat().st_mtime))
    return {"name": name, "title": title, "command": f"benchmarks/{script} (collected, {stamp})",
            "wall_s": None, "load_before": [None], "load_after": [None], "returncode": 0,
            "results": json.loads(jpath.read_text()),
            "table": mpath.read_text().strip() if mpath.exists() else ""}


def markdown(report: dict) -> str:
    m = report["machine"]
    out = [f"# pcsel benchmarks ({report['date']}{', quick' if report['quick'] else ''})", "",
           f"Machine: {m['cpu']}, {m['cores']} cores, {m['memory_gib']} GiB, Python {m['python']}. "
           "Shared machine: absolute times move with the load average (shown per benchmark); "
           "ratios are side by side in the same run.", ""]
    for e in report["benchmarks"]:
        out.append(f"## {e['title']}")
        out.append("")
        if e["wall_s"] is None:
            out.append(f"`{e['command']}`")
        else:
            out.append(f"`{e['command']}` — {e['wall_s']} s, load average before {e['load_before'][0]}, "
                       f"after {e['load_after'][0]}")
        out.append("")
        out.append(e.get("table") or f"FAILED: {e.get('error')}")
        out.append("")
    return "\n".join(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small sizes only")
    ap.add_argument("--only", nargs="*", choices=sorted(BENCHES), help="run only these")
    ap.add_argument("--mcf-args", default="", help="extra arguments for bench_mcf.py (quoted)")
    ap.add_argument("--collect", action="store_true", help="run nothing, merge existing results")
    args = ap.parse_args()
    names = args.only or list(BENCHES)
    RESULTS.mkdir(parents=True, exist_ok=True)
    report = {"machine": machine(), "date": time.strftime("%Y-%m-%d %H:%M"), "quick": args.quick,
              "benchmarks": []}
    for name in names:
        extra = args.mcf_args.split() if name == "mcf" else []
        report["benchmarks"].append(collect_one(name) if args.collect
                                    else run_one(name, args.quick, extra))
    (RESULTS / "benchmarks.json").write_text(json.dumps(report, indent=1))
    md = markdown(report)
    (RESULTS / "benchmarks.md").write_text(md + "\n")
    print(md)
    print(f"written: {RESULTS / 'benchmarks.json'}, {RESULTS / 'benchmarks.md'}")
    if any(e["returncode"] for e in report["benchmarks"]):
        sys.exit(1)


if __name__ == "__main__":
    main()
