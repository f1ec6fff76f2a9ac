"""CLI start-up: ``pcsel --help`` / ``--version`` against a bare ``import numpy``.

Each command runs ``--repeats`` times (median wall time) as a fresh process,
the commands interleaved round-robin so that a change in the shared
machine's load hits them all alike; the ratio to ``python -c "import numpy"``
measured in the same run is what to compare across machines. Also records
which heavy modules (POT, Open3D, VTK, scikit-learn, ...) each command
loaded. Writes ``benchmarks/results/startup.json`` and ``startup.md``.

    python benchmarks/bench_startup.py [--quick] [--repeats 5]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

from _common import write_results

HEAVY = ("ot", "open3d", "vtk", "sklearn", "scipy", "skimage", "zarr", "joblib", "numpy")

#: what the user types -> the CLI's arguments (None: the ``import numpy`` baseline)
COMMANDS = {
    'python -c "import numpy"': None,
    "pcsel --help": ["--help"],
    "pcsel --version": ["--version"],
    "pcsel select --help": ["select", "--help"],
}

PROBE = (
    "import sys\n"
    "sys.argv = ['pcsel'] + {args!r}\n"
    "import contextlib, io\n"
    "from pcsel.cli import main\n"
    "with contextlib.redirect_stdout(io.StringIO()):\n"
    "    try:\n"
    "        main()\n"
    "    except SystemExit:\n"
    "        pass\n"
    "print(__import__('json').dumps([m for m in {heavy!r} if m in sys.modules]))\n"
)


def command(args: list[str] | None) -> list[str]:
    if args is None:
        return [sys.executable, "-c", "import numpy"]
    script = Path(sys.executable).with_name("pcsel")  # the console script, as installed
    return [str(script), *args] if script.exists() else [sys.executable, "-m", "pcsel.cli", *args]


def run(cmd: list[str]) -> float:
    t = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True)
    wall = time.perf_counter() - t
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed: {proc.stderr.decode(errors='replace').strip()[-300:]}")
    return wall


def loaded(args: list[str]) -> list[str]:
    out = subprocess.run([sys.executable, "-c", PROBE.format(args=args, heavy=HEAVY)], capture_output=True,
                         text=True, check=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="3 runs each instead of --repeats")
    ap.add_argument("--repeats", type=int, default=5, help="runs per command (median)")
    args = ap.parse_args()
    repeats = 3 if args.quick else args.repeats
    cmds = {name: command(a) for name, a in COMMANDS.items()}
    for cmd in cmds.values():  # warm the OS file cache; not timed
        run(cmd)
    times: dict[str, list[float]] = {name: [] for name in cmds}
    load0 = os.getloadavg()
    for _ in range(repeats):
        for name, cmd in cmds.items():
            times[name].append(run(cmd))
    load1 = os.getloadavg()
    base_name = next(iter(cmds))
    base = statistics.median(times[base_name])
    rows = []
    for name, a in COMMANDS.items():
        med = statistics.median(times[name])
        rows.append({"command": name, "median_s": round(med, 4), "runs_s": [round(t, 4) for t in times[name]],
                     "ratio_to_import_numpy": round(med / base, 2),
                     "heavy_modules": ["numpy"] if a is None else loaded(a)})
    table = [f"CLI start-up, median of {repeats} runs each, interleaved (load average {load0[0]:.2f} before, "
             f"{load1[0]:.2f} after).", "",
             "| command | median (s) | x `import numpy` | heavy modules loaded |",
             "|---|---:|---:|---|"]
    for r in rows:
        table.append(f"| `{r['command']}` | {r['median_s']:.3f} | {r['ratio_to_import_numpy']:.2f} | "
                     f"{', '.join(r['heavy_modules']) or 'none'} |")
    write_results("startup", {"repeats": repeats, "load_before": load0, "load_after": load1, "rows": rows},
                  "\n".join(table))


if __name__ == "__main__":
    main()
