"""Locating and running the SUMO command-line tools shipped by the ``eclipse-sumo`` wheel.

Everything is found from the installed packages (``sumo.SUMO_HOME``, then ``$SUMO_HOME``, then the
binaries on ``PATH``), never from a fixed path. Tools run with ``SUMO_HOME`` set (for XML schema
lookups) and a non-zero exit, a crash or a timeout becomes a :class:`~cosim.errors.DataError`
naming the input file and quoting SUMO's first error lines. :func:`capture_stderr` collects what
libsumo's C++ code prints on fd 2 (its errors are not in the exceptions).
"""

from __future__ import annotations

import contextlib
import os
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Iterator
from functools import cache
from pathlib import Path

from cosim.errors import DataError, SimulationError


@cache
def sumo_home() -> Path:
    """The SUMO installation folder (holds ``bin/``, ``tools/``, ``data/``)."""
    try:
        import sumo  # the eclipse-sumo wheel

        home = getattr(sumo, "SUMO_HOME", None)
        if home and (Path(home) / "bin").is_dir():
            return Path(home)
    except ImportError:
        pass
    env = os.environ.get("SUMO_HOME")
    if env and (Path(env) / "bin").is_dir():
        return Path(env)
    exe = shutil.which("sumo")
    if exe:
        return Path(exe).resolve().parent.parent
    raise SimulationError("SUMO is not installed: pip install eclipse-sumo (or set SUMO_HOME)")


def binary(name: str) -> Path:
    """Path of a SUMO binary (``sumo``, ``netconvert``, ``netgenerate``, ``polyconvert``)."""
    for cand in (sumo_home() / "bin" / name, sumo_home() / "bin" / f"{name}.exe"):
        if cand.is_file():
            return cand
    found = shutil.which(name)
    if found:
        return Path(found)
    raise SimulationError(f"SUMO binary {name!r} not found under {sumo_home() / 'bin'}")


def tool(relpath: str) -> Path:
    """Path of a SUMO python tool, e.g. ``tool("randomTrips.py")``."""
    p = sumo_home() / "tools" / relpath
    if not p.is_file():
        raise SimulationError(f"SUMO tool {relpath!r} not found under {sumo_home() / 'tools'}")
    return p


def typemap(name: str) -> Path:
    """Path of a netconvert/polyconvert typemap, e.g. ``typemap("osmNetconvert.typ.xml")``."""
    p = sumo_home() / "data" / "typemap" / name
    if not p.is_file():
        raise SimulationError(f"SUMO typemap {name!r} not found under {p.parent}")
    return p


def tool_env() -> dict[str, str]:
    """Environment for SUMO subprocesses: ``SUMO_HOME`` and SUMO's PROJ data set, tools importing sumolib."""
    env = dict(os.environ)
    env["SUMO_HOME"] = str(sumo_home())
    proj = sumo_home() / "data" / "proj"
    if (proj / "proj.db").is_file():  # the PROJ database matching SUMO's own PROJ library
        env["PROJ_DATA"] = env["PROJ_LIB"] = str(proj)
    tools = str(sumo_home() / "tools")
    env["PYTHONPATH"] = tools + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    return env


def error_lines(text: str, limit: int = 2, fallback: int = 0) -> str:
    """SUMO's first ``Error:`` lines in ``text`` joined by "; " (else its last ``fallback`` lines)."""
    lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
    errs = [ln.removeprefix("Error: ") for ln in lines if ln.lower().startswith(("error", "fatal", "quitting"))]
    return "; ".join((errs or lines[len(lines) - fallback:] if fallback else errs)[:limit])


def run_tool(args: list[str | os.PathLike[str]], *, what: str, file: str | os.PathLike[str],
             cwd: str | os.PathLike[str] | None = None, timeout_s: float = 600.0) -> str:
    """Run a SUMO binary or python tool; return its stdout+stderr, or raise ``DataError`` naming ``file``.

    ``args[0]`` is a binary path or a ``.py`` tool (run with this interpreter)."""
    cmd = [str(a) for a in args]
    if cmd[0].endswith(".py"):
        cmd = [sys.executable, *cmd]
    try:
        proc = subprocess.run(cmd, cwd=cwd, env=tool_env(), capture_output=True, text=True,
                              timeout=timeout_s, stdin=subprocess.DEVNULL)
    except subprocess.TimeoutExpired:
        raise DataError(f"{what} took longer than {timeout_s:g} s", file=file) from None
    except OSError as exc:
        raise DataError(f"{what} could not be started: {exc}", file=file) from None
    out = (proc.stdout or "") + (proc.stderr or "")
    if proc.returncode != 0:
        how = f"crashed (signal {-proc.returncode})" if proc.returncode < 0 else f"failed (exit {proc.returncode})"
        raise DataError(f"{what} {how}: {error_lines(out, 3, fallback=3) or 'no message'}", file=file)
    return out


@contextlib.contextmanager
def capture_stderr() -> Iterator[list[str]]:
    """Capture what C++ writes to fd 2 (libsumo prints its errors there, not into exceptions)."""
    out: list[str] = []
    try:
        saved = os.dup(2)
    except OSError:
        yield out
        return
    with tempfile.TemporaryFile(mode="w+b") as tmp:
        os.dup2(tmp.fileno(), 2)
        try:
            yield out
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            tmp.seek(0)
            out.append(tmp.read().decode("utf-8", "replace"))
