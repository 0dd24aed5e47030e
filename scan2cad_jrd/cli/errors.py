"""What the CLI prints when a command fails: one line naming the path and the operation.

The project's own errors already carry the file and the reason. Anything else (an ``OSError`` from
the operating system, an unexpected exception, i.e. a bug) is described here from the exception
and its traceback, and its traceback is appended to the run's ``run.log`` when there is one
(:func:`record_traceback`; the terminal shows it only with ``-v``).
"""
from __future__ import annotations

import os
import time
import traceback
from pathlib import Path
from typing import Optional

from scan2cad_jrd.errors import DependencyError, InputError, Scan2CADError, StageError

#: Exit codes (see :mod:`scan2cad_jrd.cli.main`).
EXIT_USAGE, EXIT_DEPENDENCY, EXIT_STAGE, EXIT_INTERNAL = 2, 3, 4, 5
_PROJECT_CODES = ((InputError, EXIT_USAGE), (DependencyError, EXIT_DEPENDENCY), (StageError, EXIT_STAGE),
                  (Scan2CADError, EXIT_USAGE))
_PACKAGE = str(Path(__file__).resolve().parents[1])


def exit_code(exc: BaseException) -> int:
    """2 bad input or an OS error on a path, 3 missing dependency, 4 stage error, 5 anything else (a bug)."""
    for cls, code in _PROJECT_CODES:
        if isinstance(exc, cls):
            return code
    return EXIT_USAGE if isinstance(exc, OSError) else EXIT_INTERNAL


def _operation(exc: BaseException) -> str:
    """``"<function> (<file>:<line>)"`` of the innermost frame, plus the innermost frame of this
    package when that is a different one."""
    frames = traceback.extract_tb(exc.__traceback__)
    if not frames:
        return ""
    last = frames[-1]
    where = f"{last.name} ({Path(last.filename).name}:{last.lineno})"
    ours = [f for f in frames if os.path.abspath(f.filename).startswith(_PACKAGE)]
    if ours and ours[-1] is not last:
        o = ours[-1]
        where += f", called from {o.name} ({Path(o.filename).relative_to(Path(_PACKAGE).parent)}:{o.lineno})"
    return where


def error_line(exc: BaseException) -> str:
    """The one-line message for ``exc`` (without the ``error:`` prefix)."""
    if isinstance(exc, Scan2CADError):
        msg = str(exc)
    elif isinstance(exc, OSError):
        names = [n for n in (exc.filename, exc.filename2) if n is not None]
        what = exc.strerror or str(exc) or type(exc).__name__
        path = " -> ".join(os.fspath(n) for n in names) if names else "(no path given)"
        msg = f"{what}: {path} (during {_operation(exc)})"
    else:
        msg = f"unexpected {type(exc).__name__}: {exc} (in {_operation(exc)}; this is a bug, please report it)"
    notes = getattr(exc, "__notes__", None) or []
    return " ".join([msg.replace("\n", " "), *notes])


def record_traceback(log_path: Path, exc: BaseException) -> Optional[Path]:
    """Append ``exc``'s traceback to ``log_path`` (a run's ``run.log``) when its folder exists and
    the file can be written; returns the path (None when it could not be written). Adds a note
    naming the log to ``exc``, so the one-line message points to it."""
    path = Path(log_path)
    if not path.parent.is_dir():
        return None
    text = "".join(traceback.format_exception(exc))
    try:
        with open(path, "a", encoding="utf-8") as f:
            f.write(f"{time.strftime('%Y-%m-%d %H:%M:%S')} {os.getpid()} ERROR scan2cad_jrd.cli: "
                    f"the command failed:\n{text}")
    except OSError:
        return None
    exc.add_note(f"(traceback in {path})")
    return path
