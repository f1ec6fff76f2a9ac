"""The README's usage examples, run as written.

Every fenced code block of README.md that holds a ``pcsel`` command line (shell) and every
```python block is extracted and run, in README order, through real subprocesses: shell lines with
``bash -c`` (``pcsel`` is the venv's console script, first on PATH), python blocks as one script
each with the venv's python. The stage cache is on (the default), at the session's temporary
``$PCSEL_CACHE`` (tests/conftest.py), never the repo's ``cache/``. Each command must exit 0.

What a line is
    In a shell block, lines ending in ``\\`` are joined with the next; blank and ``#``-only lines
    are comments; a line is a command when it starts with ``$ `` or ``pcsel `` or with the name of
    a program on PATH or in the venv (``dask ...``); any other line is an output sample (``cache
    /home/me/cache: reused ...``). A trailing ``# comment`` is part of the line (bash ignores it).

Marked lines
    A command the CI cannot run (a Dask cluster, a daemon, a window that waits to be closed) carries
    ``# not run in CI: <why>`` in README.md itself; exactly those lines are skipped, with the reason.
    An unmarked line that cannot run fails.

Placeholder files
    Every working directory starts with small stand-ins for the files the README names:
    ``skull.raw`` (a copy of ../shared/data/skull_64x64x64_float32.raw, 64^3 float32; lines naming
    it are skipped, with the reason, where the shared data is absent), ``vol.npy`` (24^3 distance
    field capped at 10: 32 nested spheres), ``frames/`` (6 volumes of 24^3, a Gaussian blob moving
    and growing) and ``surfaces/`` (6 sphere meshes, PLY). Everything else -- ``res/``, ``sweep/``...
    -- is written by the commands.

Working directories (what the README implies)
    Lines of a block run in order in one folder, so ``pcsel sweep res/`` sweeps the ``res/`` written
    above it. A ``select`` whose ``--out`` already exists there (without ``--overwrite``) is an
    alternative to the earlier line (the "Using it" block: skull, frames, surfaces and a data set,
    each into ``res/``), so it starts a fresh folder. A block whose first command reads a result it
    does not write (``pcsel report res/``) runs in a copy of the latest folder holding it.

Python blocks
    The blocks are snippets of one session: a name a block uses before defining it is defined just
    before its first use from :data:`PLACEHOLDERS` (``pcsel``: imported; ``sel``: the selection the
    earlier blocks saved, ``pcsel.Selection.load("res/")`` -- so the block runs in a copy of the
    latest folder with ``res/``; ``A``, ``B``: two point clouds, the dense clouds of ``sel``'s first
    and last representatives). A name no placeholder defines fails the test.

Each command runs once (a module-scoped runner, lazily and in README order: a test runs the
commands before it first); the per-command wall times are printed at the end of the module.
"""

from __future__ import annotations

import ast
import builtins
import os
import re
import resource
import shlex
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

from .conftest import SHARED_DATA, sphere_field

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
SKULL = SHARED_DATA / "skull_64x64x64_float32.raw"
VENV_BIN = Path(sys.executable).parent
TIMEOUT = 600  # per command; the slowest took ~135 s on a loaded 2-core machine

MARKER = re.compile(r"#.*\bnot run in CI:\s*(?P<why>.+?)\s*$")
SHELL_LANGS = {"", "sh", "bash", "shell", "console"}

#: name -> (code defining it, names it needs first, results folders it reads)
PLACEHOLDERS = {
    "pcsel": ("import pcsel", (), ()),
    "sel": ('sel = pcsel.Selection.load("res/")', ("pcsel",), ("res",)),
    "A": ("A, B = sel.dense[sel.representatives[0]], sel.dense[sel.representatives[-1]]", ("sel",), ()),
    "B": ("A, B = sel.dense[sel.representatives[0]], sel.dense[sel.representatives[-1]]", ("sel",), ()),
}

#: the stand-ins every working directory starts with
INPUT_NAMES = ("skull.raw", "vol.npy", "frames", "surfaces")


# ----------------------------------------------------------------------------- parsing

@dataclass
class Command:
    lineno: int                 # README line of its first line
    block: int                  # index of its block
    kind: str                   # "shell" or "python"
    text: str                   # the command (joined) or the block's source
    marker: str | None = None   # the README's "not run in CI" reason
    placeholders: list = field(default_factory=list)
    reads: tuple = ()           # results folders it reads before writing them

    @property
    def id(self) -> str:
        first = self.text.splitlines()[0] if self.kind == "python" else self.text
        first = re.sub(r"\s+", " ", first.split(" #")[0]).strip()
        return f"L{self.lineno}-{self.kind}: {first[:70]}"

    @property
    def needs_skull(self) -> bool:
        return "skull.raw" in self.text


def _is_command(line: str) -> bool:
    if line.startswith("$ "):
        return True
    word = line.split()[0]
    path = os.pathsep.join([str(VENV_BIN), os.environ.get("PATH", "")])
    return word == "pcsel" or shutil.which(word, path=path) is not None


def _blocks(text: str):
    """(language, first content line number, lines) of every fenced block."""
    lines = text.splitlines()
    i = 0
    while i < len(lines):
        m = re.match(r"^```\s*(\S*)\s*$", lines[i])
        if not m:
            i += 1
            continue
        lang, start, body = m.group(1).lower(), i + 2, []
        i += 1
        while i < len(lines) and not lines[i].startswith("```"):
            body.append(lines[i])
            i += 1
        i += 1
        yield lang, start, body


def _shell_commands(block: int, start: int, body: list[str]):
    """Commands and output samples of a shell block."""
    commands, samples = [], []
    i = 0
    while i < len(body):
        lineno, line = start + i, body[i].rstrip()
        while line.endswith("\\") and i + 1 < len(body):
            i += 1
            line = line[:-1].rstrip() + " " + body[i].strip()
        i += 1
        stripped = line.strip()
        if not stripped or stripped.startswith("#"):
            continue
        if not _is_command(stripped):
            samples.append((lineno, stripped))
            continue
        if stripped.startswith("$ "):
            stripped = stripped[2:]
        m = MARKER.search(stripped)
        commands.append(Command(lineno, block, "shell", stripped, m.group("why") if m else None))
    return commands, samples


def _bound_names(node) -> set[str]:
    names = set()
    for n in ast.walk(node):
        if isinstance(n, ast.Name) and isinstance(n.ctx, (ast.Store, ast.Del)):
            names.add(n.id)
        elif isinstance(n, ast.Import):
            names.update((a.asname or a.name.split(".")[0]) for a in n.names)
        elif isinstance(n, ast.ImportFrom):
            names.update((a.asname or a.name) for a in n.names)
        elif isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            names.add(n.name)
    return names


def _local_names(node) -> set[str]:
    """Names a statement binds for its own use -- arguments and locals of its functions and lambdas,
    targets of its comprehensions and loops --: never placeholders."""
    names = set()
    for n in ast.walk(node):
        if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)):
            a = n.args
            names.update(x.arg for x in [*a.posonlyargs, *a.args, *a.kwonlyargs] + [a.vararg, a.kwarg] if x)
            names.update(m.id for m in ast.walk(n) if isinstance(m, ast.Name) and isinstance(m.ctx, ast.Store))
        elif isinstance(n, (ast.comprehension, ast.For, ast.AsyncFor)):
            names.update(m.id for m in ast.walk(n.target) if isinstance(m, ast.Name))
    return names


def _loaded_names(node) -> list[str]:
    seen, local = [], _local_names(node)
    for n in ast.walk(node):
        if isinstance(n, ast.Name) and isinstance(n.ctx, ast.Load) and n.id not in seen and n.id not in local:
            seen.append(n.id)
    return seen


def python_script(source: str) -> tuple[str, list[str], tuple]:
    """The block as a script: each placeholder's definition just before the line that first uses it.

    Returns the script, the placeholders used and the results folders they read. Raises
    ``NameError`` for a name that is neither defined by the block nor a placeholder.
    """
    tree = ast.parse(source)
    lines = source.splitlines()
    bound = set(dir(builtins))
    out, used, reads = [], [], []

    def define(name: str, before: list[str]) -> None:
        code, needs, files = PLACEHOLDERS[name]
        for dep in needs:
            if dep not in bound:
                define(dep, before)
        before.append(f"{code}  # placeholder for {name!r} (tests/test_readme.py)")
        bound.update(_bound_names(ast.parse(code)))
        used.append(name)
        reads.extend(f for f in files if f not in reads)

    # statements sharing a line (a; b; c) are one unit: placeholders go before the whole line
    units: list[list[ast.stmt]] = []
    for stmt in tree.body:
        if units and stmt.lineno <= units[-1][-1].end_lineno:
            units[-1].append(stmt)
        else:
            units.append([stmt])
    done = 0
    for unit in units:
        before: list[str] = []
        for stmt in unit:
            for name in _loaded_names(stmt):
                if name in bound:
                    continue
                if name not in PLACEHOLDERS:
                    raise NameError(f"README python block uses {name!r} before defining it, and "
                                    f"tests/test_readme.py has no placeholder for it")
                define(name, before)
            bound.update(_bound_names(stmt))
        first, last = unit[0].lineno - 1, unit[-1].end_lineno
        out.extend(lines[done:first])
        out.extend(before)
        out.extend(lines[first:last])
        done = last
    out.extend(lines[done:])
    return "\n".join(out) + "\n", used, tuple(reads)


def parse_readme(path: Path = README):
    """Commands (shell lines and python blocks) of the README's usage blocks, and the output samples."""
    commands, samples = [], []
    for index, (lang, start, body) in enumerate(_blocks(path.read_text())):
        if lang == "python":
            source = "\n".join(body)
            cmd = Command(start, index, "python", source)
            m = next((MARKER.search(ln) for ln in body if MARKER.search(ln)), None)
            cmd.marker = m.group("why") if m else None
            try:
                _, cmd.placeholders, cmd.reads = python_script(source)
            except (NameError, SyntaxError):
                pass  # reported by the test, with the block
            commands.append(cmd)
        elif lang in SHELL_LANGS:
            found, lines = _shell_commands(index, start, body)
            if any(c.text.split()[0] == "pcsel" for c in found):
                commands += found
                samples += lines
    for c in commands:
        if c.kind == "shell":
            c.reads = _shell_reads(c.text)
    return commands, samples


def _tokens(text: str) -> list[str]:
    try:
        return shlex.split(text, comments=True)
    except ValueError:
        return text.split()


def _shell_reads(text: str) -> tuple:
    """The input a ``pcsel`` command reads (its first argument), as a relative folder/file name."""
    t = _tokens(text)
    if len(t) >= 3 and t[0] == "pcsel" and t[1] in ("select", "sweep", "report", "view", "figure") \
            and not t[2].startswith("-") and not os.path.isabs(t[2]):
        return (Path(t[2]).parts[0],)
    return ()


def _out_arg(text: str) -> str | None:
    t = _tokens(text)
    for i, a in enumerate(t):
        if a == "--out" and i + 1 < len(t):
            return t[i + 1]
    return None


COMMANDS, SAMPLES = parse_readme()


# ----------------------------------------------------------------------------- placeholder inputs

def _write_inputs(folder: Path) -> None:
    """The small stand-ins for the README's file names (skull.raw only where the shared data is)."""
    folder.mkdir(parents=True, exist_ok=True)
    if SKULL.is_file():
        shutil.copyfile(SKULL, folder / "skull.raw")
    np.save(folder / "vol.npy", np.minimum(sphere_field(24), 10.0))
    frames = folder / "frames"
    frames.mkdir()
    ax = np.arange(24, dtype=np.float64)
    z, y, x = np.meshgrid(ax, ax, ax, indexing="ij")
    for t in range(6):
        sigma = 3.0 + 0.25 * t
        r2 = (x - 9.0 - 0.75 * t) ** 2 + (y - 11.5) ** 2 + (z - 11.5) ** 2
        np.save(frames / f"frame_{t:02d}.npy", np.exp(-r2 / (2 * sigma**2)).astype(np.float32))
    import open3d as o3d

    surfaces = folder / "surfaces"
    surfaces.mkdir()
    for k in range(6):
        mesh = o3d.geometry.TriangleMesh.create_sphere(radius=2.0 + 0.25 * k, resolution=12)
        mesh.translate((0.1 * k, 0.0, 0.0))
        o3d.io.write_triangle_mesh(str(surfaces / f"sphere_{k}.ply"), mesh)


# ----------------------------------------------------------------------------- running

@dataclass
class Outcome:
    command: Command
    cwd: Path | None = None
    returncode: int | None = None
    output: str = ""
    seconds: float = 0.0
    cpu: float = 0.0            # user + system seconds of the processes it waited for
    skipped: str | None = None


class ReadmeRun:
    """Runs the README's commands once each, in README order, on demand."""

    def __init__(self, root: Path, env: dict):
        self.root, self.env = root, env
        self.inputs = root / "inputs"
        _write_inputs(self.inputs)
        (root / "scripts").mkdir()
        self.outcomes: dict[int, Outcome] = {}
        self.block_cwd: dict[int, Path] = {}
        self.cwds: list[Path] = []
        self.next = 0

    def outcome(self, cmd: Command) -> Outcome:
        key = COMMANDS.index(cmd)
        while key not in self.outcomes:
            self.outcomes[self.next] = self._run(COMMANDS[self.next])
            self.next += 1
        return self.outcomes[key]

    # -- working directories
    def _fresh(self, cmd: Command) -> Path:
        cwd = self.root / f"L{cmd.lineno}"
        shutil.copytree(self.inputs, cwd, symlinks=True)
        self.cwds.append(cwd)
        return cwd

    def _copy_of(self, src: Path, cmd: Command) -> Path:
        cwd = self.root / f"L{cmd.lineno}"
        shutil.copytree(src, cwd, symlinks=True)
        self.cwds.append(cwd)
        return cwd

    def _cwd(self, cmd: Command) -> Path:
        cwd = self.block_cwd.get(cmd.block)
        if cwd is None:
            produced = [r for r in cmd.reads if not (self.inputs / r).exists()]
            holders = [c for c in self.cwds if produced and all((c / r).exists() for r in produced)]
            cwd = self._copy_of(holders[-1], cmd) if holders else self._fresh(cmd)
        elif cmd.kind == "shell":
            out = _out_arg(cmd.text)
            if out and (cwd / out).exists() and "--overwrite" not in _tokens(cmd.text):
                cwd = self._fresh(cmd)  # an alternative to an earlier line of the block
        self.block_cwd[cmd.block] = cwd
        return cwd

    def _run(self, cmd: Command) -> Outcome:
        if cmd.marker:
            return Outcome(cmd, skipped=f"README.md line {cmd.lineno} is marked: not run in CI: {cmd.marker}")
        if cmd.needs_skull and not SKULL.is_file():
            return Outcome(cmd, skipped=f"needs {SKULL} (the shared data), not present here")
        if cmd.kind == "python":
            try:
                script, _, _ = python_script(cmd.text)
            except (NameError, SyntaxError) as exc:
                return Outcome(cmd, returncode=-1, output=f"{type(exc).__name__}: {exc}")
            path = self.root / "scripts" / f"L{cmd.lineno}.py"
            path.write_text(script)
            argv = [sys.executable, str(path)]
        else:
            argv = ["bash", "-c", cmd.text]
        cwd = self._cwd(cmd)
        t0, r0 = time.perf_counter(), resource.getrusage(resource.RUSAGE_CHILDREN)
        try:
            r = subprocess.run(argv, cwd=cwd, env=self.env, stdin=subprocess.DEVNULL, capture_output=True,
                               text=True, timeout=TIMEOUT)
            code, output = r.returncode, r.stdout + r.stderr
        except subprocess.TimeoutExpired as exc:
            code, output = -9, f"timed out after {TIMEOUT} s\n{exc.stdout or ''}{exc.stderr or ''}"
        r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpu = (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)
        return Outcome(cmd, cwd, code, output, time.perf_counter() - t0, cpu)


@pytest.fixture(scope="module")
def readme(tmp_path_factory, request, _no_repo_cache):
    cache = os.environ["PCSEL_CACHE"]
    assert Path(cache).resolve() != (ROOT / "cache").resolve()
    env = dict(os.environ)
    env["PATH"] = os.pathsep.join([str(VENV_BIN), env.get("PATH", "")])
    env["PCSEL_CACHE"] = cache
    env.pop("DISPLAY", None)  # CI has none: `view --screenshot` must work without one
    env["_TYPER_STANDARD_TRACEBACK"] = "1"  # a crash prints a plain traceback, not a boxed one
    assert (VENV_BIN / "pcsel").is_file(), f"no pcsel console script in {VENV_BIN}"
    run = ReadmeRun(tmp_path_factory.mktemp("readme"), env)
    yield run
    ran = sorted((o for o in run.outcomes.values() if o.returncode is not None), key=lambda o: -o.seconds)
    if ran:
        lines = [f"README commands: {len(ran)} run, {sum(o.seconds for o in ran):.1f} s wall, "
                 f"{sum(o.cpu for o in ran):.1f} s CPU in all (load average {os.getloadavg()[0]:.1f}); slowest:"]
        lines += [f"  {o.seconds:6.1f} s wall {o.cpu:6.1f} s CPU  exit {o.returncode}  {o.command.id}"
                  for o in ran[:12]]
        report = request.config.pluginmanager.get_plugin("terminalreporter")
        capture = request.config.pluginmanager.get_plugin("capturemanager")
        if report is not None and capture is not None:
            with capture.global_and_fixture_disabled():
                report.write_line("")
                for ln in lines:
                    report.write_line(ln)


# ----------------------------------------------------------------------------- tests

def test_readme_has_usage_blocks():
    """The parser finds the README's examples (a format change must not silently test nothing)."""
    shell = [c for c in COMMANDS if c.kind == "shell"]
    python = [c for c in COMMANDS if c.kind == "python"]
    assert len(shell) >= 10 and len(python) >= 2, [c.id for c in COMMANDS]
    assert any(c.text.startswith("pcsel select") for c in shell)
    # a marker belongs on a command line: on an output sample it would mark nothing
    for lineno, line in SAMPLES:
        assert "not run in CI" not in line, (lineno, line)
    # every marker gives a reason
    for c in COMMANDS:
        if c.marker is not None:
            assert len(c.marker) > 5, c.id


@pytest.mark.parametrize("cmd", COMMANDS, ids=[c.id for c in COMMANDS])
def test_readme_command(readme, cmd):
    o = readme.outcome(cmd)
    if o.skipped:
        pytest.skip(o.skipped)
    shown = cmd.text
    if cmd.kind == "python" and o.returncode != -1:
        shown = python_script(cmd.text)[0]  # as run: with its placeholders
    code = o.returncode
    assert code == 0, (f"README.md line {cmd.lineno} exited {code} in {o.cwd} ({o.seconds:.1f} s):\n"
                       f"{shown}\n--- output (last 4000 characters):\n{o.output[-4000:]}")
