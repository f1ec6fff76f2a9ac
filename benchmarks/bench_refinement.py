"""Refinement schemes side by side: representatives and time of ``greedy``, ``split`` and ``optimal``.

For each data set -- the built-in ones (``pcsel.datasets``: ``distorted-sphere``,
``gauss-blob``, ``bucky-ball`` over its default sub-range, ``5jets`` at its
default isovalue, ``rayleigh-taylor`` at 64x64x128) and the CT skull
(skipped when ``../shared/data`` lacks it) -- one process runs
``pcsel.select`` once (32 levels, 4096 dense points, the surface deviation,
jobs=1) for the paths, then refines every path again with each scheme at
epsilon 0.5, 1 and 2 cells, each (scheme, epsilon) **cold**: a fresh memo,
no cache, so its time is everything its windows compute (plans, motions,
deviations). Schemes:

- ``greedy`` (the paper's), ``split``;
- ``optimal`` with its default bound (``pcsel.refinement.OPTIMAL_MAX_FAILURES``
  consecutive infeasible windows per start);
- ``exact``: ``optimal`` without any bound (the true optimum), to measure the
  bound's effect: windows tested (distinct windows whose transport plan was
  computed) and whether the answer changes.

Usage::

    python benchmarks/bench_refinement.py            # all data sets (about an hour on 2 cores)
    python benchmarks/bench_refinement.py --quick    # two small data sets, 12 levels (minutes)
    python benchmarks/bench_refinement.py --data gauss-blob skull

Writes ``benchmarks/results/refinement.json`` and ``refinement.md`` (and each data set's
``refinement-<name>.json`` as soon as it is done; ``--collect`` merges those). The
machine may be shared: compare times within a row (the load average is
recorded per data set), not across runs.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

from _common import RESULTS, run_isolated, write_results

HERE = Path(__file__).resolve().parent
EPS = (0.5, 1.0, 2.0)
SCHEMES = ("greedy", "split", "optimal", "exact")
DATA = ("distorted-sphere", "gauss-blob", "bucky-ball", "5jets", "rayleigh-taylor", "skull")

CHILD = r"""
import json, sys, time
sys.path.insert(0, {bench!r})
import pcsel, pcsel.datasets as ds
from pcsel.cache import Reuse
from pcsel.pipeline import deviation_radius
from pcsel.refinement import refine, OPTIMAL_MAX_FAILURES
name, levels, dense, coarse, eps_list = {name!r}, {levels!r}, {dense!r}, {coarse!r}, {eps!r}
kw = dict(dense_points=dense, coarse_points=coarse, jobs=1)
if name == "skull":
    source = ds.skull()
elif name == "rayleigh-taylor":
    source = ds.rayleigh_taylor(tuple({rt_shape!r}))
else:
    source = name
if name != "5jets":
    kw["levels"] = levels
t = time.perf_counter()
sel = pcsel.select(source, epsilon=min(eps_list), **kw)
select_s = time.perf_counter() - t
p = sel.parameters
unit, radius = float(p["epsilon_unit"]), deviation_radius(p.get("resolution"))
area = {{c.node: c.area for c in sel.components}}
rows = []
for scheme in {schemes!r}:
    method = "optimal" if scheme == "exact" else scheme
    bounds = dict(max_failures=None, max_window=None) if scheme == "exact" else {{}}
    for e in eps_list:
        reuse = Reuse()
        reps = set()
        t = time.perf_counter()
        for path in sel.paths:
            segs = refine([sel.dense[n] for n in path], [area[n] for n in path], e * unit, method=method,
                          deviation="surface", meshes=[sel.surfaces[n] for n in path], radius=radius,
                          memo={{}}, reuse=reuse, **bounds)
            for s in segs:
                reps |= {{path[s.start], path[s.end]}}
        rows.append(dict(scheme=scheme, epsilon=e, kept=len(reps), seconds=round(time.perf_counter() - t, 2),
                         windows=reuse.computed["plan"], representatives=sorted(map(list, reps))))
        print(f"{{name}} {{scheme}} eps {{e}}: kept {{len(reps)}}, {{rows[-1]['seconds']}} s, "
              f"{{rows[-1]['windows']}} windows", file=sys.stderr, flush=True)
ends = sum(1 if len(q) == 1 else 2 for q in sel.paths)
import subprocess
commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                        cwd={bench!r}).stdout.strip()
from pcsel.cache import code_fingerprint
print(json.dumps(dict(data=name, commit=commit, code=code_fingerprint("refinement")[:12], levels=len(sel.levels),
                      components=len(sel.components), paths=len(sel.paths),
                      longest=max(len(q) for q in sel.paths), path_ends=ends, select_s=round(select_s, 1),
                      bound=OPTIMAL_MAX_FAILURES, rows=rows)))
"""


def one(name: str, levels: int, dense: int, coarse: int, eps, rt_shape, quick: bool) -> dict | None:
    """One data set in its own process; its result is kept in ``results/refinement-<name>.json`` at once
    (a long run keeps what it finished; ``--collect`` merges them)."""
    if name == "skull":
        from pcsel.datasets import SKULL_PATH

        if not SKULL_PATH.is_file():
            print(f"skull: {SKULL_PATH} absent, skipped", flush=True)
            return None
    load = [round(x, 2) for x in os.getloadavg()]
    r = run_isolated(CHILD.format(bench=str(HERE), name=name, levels=levels, dense=dense, coarse=coarse,
                                  eps=list(eps), rt_shape=list(rt_shape), schemes=list(SCHEMES)), guard_gib=12)
    r["load_before"], r["load_after"] = load, [round(x, 2) for x in os.getloadavg()]
    r["quick"] = quick
    (RESULTS / f"refinement-{name}.json").write_text(json.dumps(r, indent=1))
    by = {(row["scheme"], row["epsilon"]): row for row in r["rows"]}
    for e in eps:
        cells = "  ".join(f"{s} {by[(s, e)]['kept']} ({by[(s, e)]['seconds']} s, {by[(s, e)]['windows']} w)"
                          for s in SCHEMES)
        print(f"{name:17s} eps {e:<4g} {cells}", flush=True)
    return r


def markdown(results: list[dict], eps) -> str:
    lines = ["Representatives kept (refinement seconds, cold, jobs=1) per scheme, surface deviation; "
             "'windows': distinct windows tested (transport plans computed) by greedy / optimal (bounded) / "
             "exact; 'bound': whether the default bound changed optimal's answer against the exact optimum.", "",
             "| data | levels | components | path ends | epsilon | greedy | split | optimal | exact optimum | "
             "windows greedy / optimal / exact | bound changed the answer |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in results:
        by = {(row["scheme"], row["epsilon"]): row for row in r["rows"]}
        for e in eps:
            g, s, o, x = (by[(k, e)] for k in SCHEMES)
            changed = ("no" if o["representatives"] == x["representatives"] else
                       f"yes ({o['kept']} vs {x['kept']})" if o["kept"] != x["kept"] else "same count, other nodes")
            lines.append(f"| {r['data']} | {r['levels']} | {r['components']} | {r['path_ends']} | {e:g} | "
                         f"{g['kept']} ({g['seconds']:.1f} s) | {s['kept']} ({s['seconds']:.1f} s) | "
                         f"{o['kept']} ({o['seconds']:.1f} s) | {x['kept']} ({x['seconds']:.1f} s) | "
                         f"{g['windows']} / {o['windows']} / {x['windows']} | {changed} |")
    tot = {k: sum(row["windows"] for r in results for row in r["rows"] if row["scheme"] == k) for k in SCHEMES}
    secs = {k: sum(row["seconds"] for r in results for row in r["rows"] if row["scheme"] == k) for k in SCHEMES}
    lines += ["", f"All rows: windows tested greedy {tot['greedy']}, split {tot['split']}, optimal {tot['optimal']}, "
              f"exact {tot['exact']}; refinement seconds greedy {secs['greedy']:.0f}, split {secs['split']:.0f}, "
              f"optimal {secs['optimal']:.0f}, exact {secs['exact']:.0f}. Bound: "
              f"{results[0]['bound'] if results else '-'} consecutive infeasible windows per start.",
              "", "Code per data set (HEAD, and the refinement stage's code fingerprint -- the working tree may "
              "differ from HEAD): " + ", ".join(f"{r['data']} {r.get('commit', '?')}/{r.get('code', '?')}"
                                                for r in results) + "."]
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="two small data sets, 12 levels, 1024 dense points")
    ap.add_argument("--data", nargs="*", choices=DATA, help="which data sets (default: all)")
    ap.add_argument("--collect", action="store_true", help="run nothing: merge the per-data-set results there")
    args = ap.parse_args()
    if args.quick:
        names, levels, dense, coarse, rt = args.data or ["distorted-sphere", "gauss-blob"], 12, 1024, 128, (32, 32, 64)
    else:
        names, levels, dense, coarse, rt = args.data or list(DATA), 32, 4096, 256, (64, 64, 128)
    if args.collect:
        files = [RESULTS / f"refinement-{n}.json" for n in (args.data or DATA)]
        results = [json.loads(f.read_text()) for f in files if f.is_file()]
        results = [r for r in results if r.get("quick", False) == args.quick]
    else:
        results = [r for r in (one(n, levels, dense, coarse, EPS, rt, args.quick) for n in names) if r is not None]
    write_results("refinement", {"quick": args.quick, "epsilons": list(EPS), "schemes": list(SCHEMES),
                                 "rayleigh_taylor_shape": list(rt), "results": results}, markdown(results, EPS))


if __name__ == "__main__":
    main()
