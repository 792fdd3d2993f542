"""Progress bars of the study's phases (tqdm; off with ``--no-progress``)."""

from __future__ import annotations


def bar(iterable, progress: bool | None, **kw):
    """tqdm over ``iterable``; ``progress`` False hides it, None lets tqdm decide."""
    from tqdm import tqdm

    return tqdm(iterable, disable=progress is False, **kw)
