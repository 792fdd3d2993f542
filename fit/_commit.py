"""A command's outputs written all at once, after everything they report has been computed.

`commit` runs every writer on a temp path beside its file, then renames them all into place in
order (the completion marker, params.json, last), inside one `fit._signals.deferred` section: a
Ctrl-C waits for the commit's end, and a failing writer leaves no new file (the temps are
removed; folders the commit made are removed again when left empty) and the previous outputs
untouched.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Callable, Sequence

from . import _signals

#: A file to write: (its path, a function that writes it to the path it is given).
Output = tuple[str, Callable[[str], None]]


def _made_dirs(path: str) -> list[str]:
    """The folders `os.makedirs(path)` would create, deepest first."""
    out = []
    while path and not os.path.exists(path):
        out.append(path)
        parent = os.path.dirname(path)
        if parent == path:
            break
        path = parent
    return out


def commit(outputs: Sequence[Output]) -> None:
    """Write `outputs` (in order; put the completion marker last) all or none."""
    with _signals.deferred():
        made: list[str] = []
        temps: list[tuple[str, str]] = []
        try:
            for path, write in outputs:
                folder = os.path.dirname(os.path.abspath(path))
                made += [d for d in _made_dirs(folder) if d not in made]
                os.makedirs(folder, exist_ok=True)
                fd, tmp = tempfile.mkstemp(prefix=f".{os.path.basename(path)}.",
                                           suffix=".tmp", dir=folder)
                os.close(fd)
                temps.append((tmp, path))
                write(tmp)
            umask = os.umask(0)
            os.umask(umask)
            for tmp, path in temps:
                os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600
                os.replace(tmp, path)
        except BaseException:
            for tmp, _ in temps:
                with contextlib.suppress(FileNotFoundError):
                    os.remove(tmp)
            for d in sorted(made, key=len, reverse=True):
                with contextlib.suppress(OSError):
                    os.rmdir(d)  # only when empty: a folder that held files before stays
            raise
