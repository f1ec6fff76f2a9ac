"""Errors pcsel raises on purpose, and the one place parameters are validated.

Every user-facing problem is a :class:`PcselError` (a ``ValueError``) whose
message is one line naming the parameter or file. The CLI turns these into a
red one-line message and exit code 1; anything else is a bug.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import Any

__all__ = [
    "PcselError",
    "InputError",
    "ParameterError",
    "SolverError",
    "check_positive",
    "check_int",
    "check_choice",
    "check_nonnegative",
    "check_memory",
    "format_bytes",
]


class PcselError(ValueError):
    """A problem pcsel detected and can explain in one line."""


class InputError(PcselError):
    """An input file, folder or array cannot be used (names the file)."""


class ParameterError(PcselError):
    """A parameter breaks its rule (names the parameter, the rule, the value)."""


class SolverError(PcselError):
    """A numerical solver failed and no fallback could recover."""


def _fail(name: str, func: str, rule: str, value: Any) -> ParameterError:
    return ParameterError(f"The '{name}' parameter of {func} must be {rule}. Got {value!r} instead.")


def _is_real(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def check_positive(name: str, value: Any, func: str) -> float:
    """Return ``value`` as float if it is a finite number > 0, else raise."""
    if not _is_real(value) and not hasattr(value, "__float__"):
        raise _fail(name, func, "a number > 0", value)
    v = float(value)
    if not math.isfinite(v) or v <= 0:
        raise _fail(name, func, "a finite number > 0", value)
    return v


def check_nonnegative(name: str, value: Any, func: str) -> float:
    """Return ``value`` as float if it is a finite number >= 0, else raise."""
    if not _is_real(value) and not hasattr(value, "__float__"):
        raise _fail(name, func, "a number >= 0", value)
    v = float(value)
    if not math.isfinite(v) or v < 0:
        raise _fail(name, func, "a finite number >= 0", value)
    return v


def check_int(name: str, value: Any, func: str, minimum: int = 1) -> int:
    """Return ``value`` as int if it is an integer >= ``minimum``, else raise."""
    if isinstance(value, bool) or not isinstance(value, (int,)) and not (
        hasattr(value, "__index__")
    ):
        raise _fail(name, func, f"an integer >= {minimum}", value)
    v = int(value)
    if v < minimum:
        raise _fail(name, func, f"an integer >= {minimum}", value)
    return v


def check_choice(name: str, value: Any, func: str, choices: Iterable[str]) -> str:
    """Return ``value`` if it is one of ``choices``, else raise."""
    choices = tuple(choices)
    if value not in choices:
        raise _fail(name, func, "one of " + ", ".join(repr(c) for c in choices), value)
    return value


_UNITS = {"": 1, "B": 1, "K": 2**10, "KB": 2**10, "KIB": 2**10, "M": 2**20, "MB": 2**20, "MIB": 2**20,
          "G": 2**30, "GB": 2**30, "GIB": 2**30, "T": 2**40, "TB": 2**40, "TIB": 2**40}


def check_memory(name: str, value: Any, func: str) -> float | None:
    """Return a memory limit in bytes: ``None`` (the default), a number of
    bytes > 0, a size string (``"512M"``, ``"8G"``, ``"1.5T"``) or
    ``"unlimited"`` (``inf``); else raise."""
    if value is None:
        return None
    rule = "a size > 0 in bytes or like '8G', or 'unlimited'"
    if isinstance(value, str):
        text = value.strip().upper().replace(" ", "")
        if text in ("UNLIMITED", "INF", "NONE"):
            return math.inf
        num = text.rstrip("KMGTIB")
        unit = text[len(num):]
        try:
            v = float(num) * _UNITS[unit]
        except (ValueError, KeyError):
            raise _fail(name, func, rule, value) from None
    elif _is_real(value) or hasattr(value, "__float__"):
        v = float(value)
    else:
        raise _fail(name, func, rule, value)
    if math.isnan(v) or v <= 0:
        raise _fail(name, func, rule, value)
    return v


def format_bytes(n: float) -> str:
    """``1536`` -> ``"1.5 KiB"``: sizes in messages."""
    if not math.isfinite(n):
        return "unlimited"
    for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB"):
        if abs(n) < 1024 or unit == "PiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024.0
    return f"{n:.1f} EiB"  # pragma: no cover


#: Seconds a reading of the available memory is reused (the transport solver asks once per plan).
MEMORY_READING_S = 0.25
_memory_reading: tuple[float, int] | None = None


def available_memory() -> int:
    """Bytes of memory available now (``MemAvailable``), else physical memory (the one place asked).

    A reading is reused for :data:`MEMORY_READING_S` seconds.
    """
    import os
    import time

    global _memory_reading
    now = time.monotonic()
    if _memory_reading is not None and 0.0 <= now - _memory_reading[0] < MEMORY_READING_S:
        return _memory_reading[1]
    try:
        with open("/proc/meminfo", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    value = int(line.split()[1]) * 1024
                    _memory_reading = (now, value)
                    return value
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):  # pragma: no cover - not POSIX
        return 16 * 2**30
