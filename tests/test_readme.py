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

When they run
    Each command runs once. The commands start when the session starts (tests/conftest.py), one
    at a time in the background of the other tests -- they are subprocesses in folders of their
    own and share nothing with the other tests but the session's stage cache, which is content-keyed
    and safe for concurrent runs -- and this module's tests, run last, collect the outcomes; from
    then on two run at a time. Commands whose folders are independent run in any order (the
    longest chains first); within a folder, and for a block that reads a result of an earlier one,
    the order is the README's (:class:`ReadmeRun` says how), and every decision taken without
    waiting for the commands before is checked against the rules above once they have run (a
    command run in another folder than README order would give it fails its test). The
    per-command wall and CPU times are printed at the end of the module.
"""

from __future__ import annotations

import ast
import builtins
import os
import re
import shlex
import shutil
import subprocess
import sys
import threading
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


# ----------------------------------------------------------------------------- the plan: when a command may start

#: output folder of a command run without --out
DEFAULT_OUT = {"select": "pcsel-results", "demo": "pcsel-demo", "sweep": "pcsel-sweep", "figure": "figure.png"}
#: options whose value is a path the command writes
PATH_OPTIONS = ("--out", "--screenshot", "--cache")


def _relative(arg: str) -> Path | None:
    p = Path(arg)
    return None if p.is_absolute() or not p.parts else p


def _static_writes(cmd: Command) -> set | None:
    """The relative paths a command may create or change in its working directory (None: anything).

    Only the scheduler uses this, to know which folders a later command cannot depend on; every
    decision taken on it is checked against the sequential rule afterwards (:meth:`ReadmeRun.check`).
    """
    if cmd.kind == "python":
        return None
    t = _tokens(cmd.text)
    if len(t) < 2 or t[0] != "pcsel":
        return None
    sub, writes = t[1], set()
    for i, a in enumerate(t):
        name, eq, value = a.partition("=")
        if not eq:
            value = t[i + 1] if i + 1 < len(t) else ""
        if name in PATH_OPTIONS and _relative(value) is not None:
            writes.add(_relative(value))
    if sub in DEFAULT_OUT and "--out" not in t and not any(a.startswith("--out=") for a in t):
        writes.add(Path(DEFAULT_OUT[sub]))
    if sub in ("report", "view", "figure", "export", "sweep"):  # they write into (or next to) their results
        if len(t) > 2 and not t[2].startswith("-") and _relative(t[2]) is not None:
            writes.add(_relative(t[2]))
    elif sub not in ("select", "demo", "datasets", "cache") and not sub.startswith("-"):
        return None  # a command this plan does not know
    return writes


def _weight(cmd: Command) -> float:
    """Rough relative run time, for the order of independent commands (longest chains first)."""
    if cmd.kind == "python":
        return 1.0 if re.search(r"\b(select|sweep)\(", cmd.text) else 0.4
    t = _tokens(cmd.text)
    if len(t) > 1 and t[0] == "pcsel" and t[1] in ("select", "demo", "sweep"):
        return 1.5 if "--no-cache" in t else 1.0
    return 0.25


@dataclass
class Outcome:
    command: Command
    cwd: Path | None = None
    returncode: int | None = None
    output: str = ""
    seconds: float = 0.0
    cpu: float = 0.0            # user + system seconds of the process (and the processes it waited for)
    skipped: str | None = None
    how: str = ""               # how its working directory came about


class _Popen(subprocess.Popen):
    """Popen that keeps its own child's resource usage (wait4): commands run concurrently, so the
    RUSAGE_CHILDREN totals of this process cannot be split between them."""

    rusage = None

    def _try_wait(self, wait_flags):
        try:
            pid, sts, ru = os.wait4(self.pid, wait_flags)
        except ChildProcessError:
            return self.pid, 0
        if pid == self.pid:
            self.rusage = ru
        return pid, sts


class ReadmeRun:
    """Runs the README's commands, each once, in worker threads (``lanes`` at a time).

    Each command runs in the working directory the sequential rules of the module docstring give
    it, and starts when that directory and the files it reads are what they would be had every
    command before it run in README order:

    * the first command of a block that reads nothing it has to find (``pcsel demo``, a python
      block defining its own names) starts a fresh folder at once;
    * a later line of a block runs after the line before it, in its folder -- or, when its ``--out``
      is already there, in a fresh folder (an alternative); where a line above it in the same
      folder writes that ``--out`` (``--out res/`` after ``--out res/``) it starts at once;
    * a block whose first command reads a result (``pcsel report res/``, a python block using
      ``sel``) waits for the latest earlier folder that may hold it, and for the commands writing
      into that folder, to finish; folders whose commands cannot write it are not waited for.

    The decisions taken without waiting are checked once the commands before are done
    (:meth:`check`): each must be the one the sequential rules give, else the command's test fails.
    Independent folders run concurrently; the stage cache ($PCSEL_CACHE) is shared as before (it
    is content-keyed and safe for concurrent runs; results are identical with and without it).
    """

    def __init__(self, root: Path, env: dict, commands: list[Command], lanes: int = 1):
        self.root, self.env, self.commands = root, env, list(commands)
        self.inputs = root / "inputs"
        _write_inputs(self.inputs)
        (root / "scripts").mkdir()
        self.lock = threading.Condition()
        self.lanes = lanes
        self.outcomes: dict[int, Outcome] = {}
        self.running: dict[int, _Popen | None] = {}
        self.cwd_of: dict[int, Path] = {}
        self.how: dict[int, tuple] = {}      # ("fresh",) | ("copy", creator) | ("same", prev) | ("alternative", prev)
        self.stopped = False
        self.t0, self.t1 = time.perf_counter(), None
        self._plan()
        with self.lock:
            for i in self.skip:
                self.outcomes[i] = Outcome(self.commands[i], skipped=self.skip[i])
            self._dispatch()

    # -- the static plan
    def _skip_reason(self, cmd: Command) -> str | None:
        if cmd.marker:
            return f"README.md line {cmd.lineno} is marked: not run in CI: {cmd.marker}"
        if cmd.needs_skull and not SKULL.is_file():
            return f"needs {SKULL} (the shared data), not present here"
        return None

    def _plan(self) -> None:
        cmds = self.commands
        present = {Path(p.name) for p in self.inputs.iterdir()}
        self.skip = {i: r for i, c in enumerate(cmds) if (r := self._skip_reason(c))}
        self.prev: dict[int, int] = {}           # previous command (not skipped) of the block
        self.first: set[int] = set()             # first command (not skipped) of its block
        self.produced: dict[int, list] = {}      # first commands: results they read from an earlier folder
        self.predicted: set[int] = set()         # alternatives started at once (checked later)
        self.block_of: dict[int, list] = {}      # command -> commands (not skipped) of its block
        last, contents, blocks = {}, {}, {}
        for i, c in enumerate(cmds):
            if i in self.skip:
                continue
            self.block_of[i] = blocks.setdefault(c.block, [])
            self.block_of[i].append(i)
            writes = _static_writes(c)
            if c.block not in last:
                self.first.add(i)
                self.produced[i] = [r for r in c.reads if not (self.inputs / r).exists()]
                contents[c.block] = None if self.produced[i] or writes is None else present | writes
            else:
                self.prev[i] = last[c.block]
                out, known = _out_arg(c.text), contents[c.block]
                if (c.kind == "shell" and out and "--overwrite" not in _tokens(c.text) and known is not None
                        and _relative(out) in known):
                    self.predicted.add(i)
                    known = present
                contents[c.block] = None if known is None or writes is None else known | writes
            last[c.block] = i
        # the commands that may start a folder of their own, and what such a folder may hold (None: anything)
        self.creators = sorted(self.first | {i for i in self.prev if self.commands[i].kind == "shell"
                                             and _out_arg(self.commands[i].text)
                                             and "--overwrite" not in _tokens(self.commands[i].text)})
        self.may_hold: dict[int, set | None] = {}
        for c in self.creators:
            names = {p.parts[0] for p in present}
            for j in self.block_of[c]:
                if j < c:
                    continue
                w = _static_writes(self.commands[j])
                if w is None or (j == c and self.produced.get(c)):
                    names = None
                    break
                names |= {p.parts[0] for p in w}
            self.may_hold[c] = names
        # priorities: the longest chain of dependent commands first
        deps: dict[int, set] = {i: set() for i in self.block_of}
        for i in self.block_of:
            if i in self.prev and i not in self.predicted:
                deps[i].add(self.prev[i])
            if self.produced.get(i):
                for c in reversed([c for c in self.creators if c < i]):
                    held = self.may_hold[c]
                    if held is not None and not set(self.produced[i]) <= held:
                        continue
                    deps[i].update(j for j in self.block_of[c] if j >= c)
                    if held is not None:
                        break
        self.tail = {}
        for i in sorted(self.block_of, reverse=True):
            after = [self.tail[j] for j in self.block_of if i in deps[j]]
            self.tail[i] = _weight(self.commands[i]) + max(after, default=0.0)

    # -- scheduling (under self.lock)
    def _done(self, i: int) -> bool:
        return i in self.outcomes

    def _decision(self, i: int):
        """How command ``i`` would get its working directory now, or None if it must wait."""
        if i in self.predicted:
            return ("alternative", self.prev[i])
        if i in self.prev:
            p = self.prev[i]
            if not self._done(p):
                return None
            out = _out_arg(self.commands[i].text)
            if out and (self.cwd_of[p] / out).exists() and "--overwrite" not in _tokens(self.commands[i].text):
                return ("alternative", p)  # an alternative to an earlier line of the block
            return ("same", p)
        produced = self.produced[i]
        if not produced:
            return ("fresh",)
        for c in reversed([c for c in self.creators if c < i]):
            held = self.may_hold[c]
            if held is not None and not set(produced) <= held:
                continue  # its folder cannot hold what this block reads
            if c not in self.how:
                return None
            if self.how[c][0] == "same":
                continue  # it started no folder
            if not all(self._done(j) for j in self.block_of[c] if j >= c):
                return None
            if all((self.cwd_of[c] / r).exists() for r in produced):
                return ("copy", c)
        return ("fresh",)

    def _dispatch(self) -> None:
        if self.stopped:
            return
        waiting = [i for i in self.block_of if i not in self.how and i not in self.outcomes]
        if not waiting:
            return
        ready = []
        for i in waiting:
            d = self._decision(i)
            if d is not None:
                ready.append((-self.tail[i], i, d))
        ready.sort()
        for _, i, d in ready[: max(0, self.lanes - len(self.running))]:
            self.how[i] = d
            self.cwd_of[i] = self.cwd_of[d[1]] if d[0] == "same" else self.root / f"L{self.commands[i].lineno}"
            self.running[i] = None
            threading.Thread(target=self._work, args=(i, d), name=f"readme-L{self.commands[i].lineno}",
                             daemon=True).start()
        if not self.running and not ready:  # nothing runs, nothing can start: a bug of this plan
            for i in waiting:
                self.outcomes[i] = Outcome(self.commands[i], returncode=-1,
                                           output="tests/test_readme.py: no order found to run this command in")
            self.lock.notify_all()

    def set_lanes(self, lanes: int) -> None:
        with self.lock:
            self.lanes = lanes
            self._dispatch()

    def stop(self) -> None:
        """No new commands; kill the running ones (the session ends before their tests ran)."""
        with self.lock:
            self.stopped = True
            procs = [p for p in self.running.values() if p is not None]
        for p in procs:
            try:
                p.kill()
            except OSError:
                pass

    # -- running
    def _work(self, i: int, how: tuple) -> None:
        cmd, cwd = self.commands[i], self.cwd_of[i]
        t0 = time.perf_counter()
        try:
            if how[0] == "copy":
                shutil.copytree(self.cwd_of[how[1]], cwd, symlinks=True)
            elif how[0] != "same":
                shutil.copytree(self.inputs, cwd, symlinks=True)
            o = self._run(i, cmd, cwd)
        except BaseException as exc:  # noqa: BLE001 - reported by the command's test
            import traceback

            o = Outcome(cmd, cwd, -1, f"tests/test_readme.py could not run it: {exc!r}\n{traceback.format_exc()}",
                        time.perf_counter() - t0)
        o.how = {"fresh": "a fresh folder", "same": "the folder of the line above",
                 "alternative": "a fresh folder (an alternative to the line above)",
                 "copy": f"a copy of {self.cwd_of.get(how[-1], '')}"}[how[0]]
        with self.lock:
            self.outcomes[i] = o
            del self.running[i]
            if len(self.outcomes) == len(self.commands):
                self.t1 = time.perf_counter()
            self._dispatch()
            self.lock.notify_all()

    def _run(self, i: int, cmd: Command, cwd: Path) -> Outcome:
        if cmd.kind == "python":
            try:
                script, _, _ = python_script(cmd.text)
            except (NameError, SyntaxError) as exc:
                return Outcome(cmd, cwd, -1, f"{type(exc).__name__}: {exc}")
            path = self.root / "scripts" / f"L{cmd.lineno}.py"
            path.write_text(script)
            argv = [sys.executable, str(path)]
        else:
            argv = ["bash", "-c", cmd.text]
        t0 = time.perf_counter()
        with self.lock:
            if self.stopped:
                return Outcome(cmd, cwd, -1, "not run: the session ended first")
            proc = self.running[i] = _Popen(argv, cwd=cwd, env=self.env, stdin=subprocess.DEVNULL,
                                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            stdout, stderr = proc.communicate(timeout=TIMEOUT)
            code, output = proc.returncode, stdout + stderr
        except subprocess.TimeoutExpired:
            proc.kill()
            stdout, stderr = proc.communicate()
            code, output = -9, f"timed out after {TIMEOUT} s\n{stdout or ''}{stderr or ''}"
        ru = proc.rusage
        cpu = (ru.ru_utime + ru.ru_stime) if ru is not None else float("nan")
        return Outcome(cmd, cwd, code, output, time.perf_counter() - t0, cpu)

    # -- results
    def _wait(self, indices) -> None:
        with self.lock:
            while not all(self._done(i) for i in indices):
                self.lock.wait(timeout=5)

    def outcome(self, cmd: Command) -> Outcome:
        i = self.commands.index(cmd)
        self._wait([i])
        return self.outcomes[i]

    def check(self, cmd: Command) -> str | None:
        """A decision taken without waiting, checked against the sequential rules once every command
        before has run: None when it is theirs, else what went wrong."""
        i = self.commands.index(cmd)
        how = self.how.get(i)
        if how is None or how[0] == "same" or (how[0] == "fresh" and not self.produced.get(i)):
            return None  # skipped, decided on the finished line above, or a block reading nothing
        self._wait(range(i))
        if how[0] == "alternative":
            p, out = how[1], _out_arg(cmd.text)
            if (self.cwd_of[p] / out).exists():
                return None
            return (f"it was run in a fresh folder as an alternative to line {self.commands[p].lineno}, but that "
                    f"line's folder {self.cwd_of[p]} has no {out}: run in order, it would have run there")
        produced = self.produced.get(i) or []
        holders = [c for c in self.creators if c < i and self.how.get(c, ("same",))[0] != "same"
                   and produced and all((self.cwd_of[c] / r).exists() for r in produced)]
        want = holders[-1] if holders else None
        got = how[1] if how[0] == "copy" else None
        if want == got:
            return None
        name = lambda c: "a fresh folder" if c is None else f"a copy of {self.cwd_of[c]}"  # noqa: E731
        return f"it was run in {name(got)}; run in order, it would have run in {name(want)}"

    def summary(self) -> list[str]:
        ran = sorted((o for o in self.outcomes.values() if o.returncode is not None), key=lambda o: -o.seconds)
        if not ran:
            return []
        span = (self.t1 or time.perf_counter()) - self.t0
        lines = [f"README commands: {len(ran)} run, {sum(o.seconds for o in ran):.1f} s wall and "
                 f"{sum(o.cpu for o in ran):.1f} s CPU in all, done {span:.1f} s after they started (in the "
                 f"background of the other tests, up to {self.lanes} at a time; load average "
                 f"{os.getloadavg()[0]:.1f}); slowest:"]
        lines += [f"  {o.seconds:6.1f} s wall {o.cpu:6.1f} s CPU  exit {o.returncode}  {o.command.id}"
                  for o in ran[:12]]
        return lines


#: commands run at a time once the README's tests are reached (before: one, next to the other tests)
LANES = max(1, min(2, os.cpu_count() or 1))
_RUN: ReadmeRun | None = None


def start(tmp_path_factory, wanted=None) -> ReadmeRun:
    """Start running the README's commands (up to the last of ``wanted``), one at a time, in the
    background; tests/conftest.py calls this when the session starts, so they run while the other
    tests do (this module's tests run last)."""
    global _RUN
    if _RUN is None:
        cache = os.environ["PCSEL_CACHE"]
        assert Path(cache).resolve() != (ROOT / "cache").resolve()
        env = dict(os.environ)
        env["PATH"] = os.pathsep.join([str(VENV_BIN), env.get("PATH", "")])
        env["PCSEL_CACHE"] = cache
        env.pop("DISPLAY", None)  # CI has none: `view --screenshot` must work without one
        env["_TYPER_STANDARD_TRACEBACK"] = "1"  # a crash prints a plain traceback, not a boxed one
        assert (VENV_BIN / "pcsel").is_file(), f"no pcsel console script in {VENV_BIN}"
        last = max((COMMANDS.index(c) for c in (wanted or COMMANDS)), default=-1)
        _RUN = ReadmeRun(tmp_path_factory.mktemp("readme"), env, COMMANDS[: last + 1], lanes=1)
    return _RUN


def stop() -> None:
    if _RUN is not None:
        _RUN.stop()


@pytest.fixture(scope="module")
def readme(tmp_path_factory, request, _no_repo_cache):
    run = start(tmp_path_factory)
    run.set_lanes(LANES)  # the other tests are done: run the rest two at a time
    yield run
    lines = run.summary()
    report = request.config.pluginmanager.get_plugin("terminalreporter")
    capture = request.config.pluginmanager.get_plugin("capturemanager")
    if lines and report is not None and capture is not None:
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
    wrong = readme.check(cmd)
    assert wrong is None, f"README.md line {cmd.lineno} ran out of order (a bug of tests/test_readme.py): {wrong}"
    shown = cmd.text
    if cmd.kind == "python" and o.returncode != -1:
        shown = python_script(cmd.text)[0]  # as run: with its placeholders
    code = o.returncode
    assert code == 0, (f"README.md line {cmd.lineno} exited {code} in {o.cwd} ({o.how}; {o.seconds:.1f} s):\n"
                       f"{shown}\n--- output (last 4000 characters):\n{o.output[-4000:]}")
