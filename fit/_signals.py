"""Ctrl-C for the command-line tools: from a command's first line, every SIGINT ends the process
with exit code 130 and one line on stderr, wherever it lands.

Python's own KeyboardInterrupt does not promise that: one raised inside a garbage-collector
callback or a finaliser is swallowed (JAX has such a callback), a library may turn it into
another error, and XLA's or Ray's C++ threads can abort the interpreter's exit when they are
still running. So the handler (`install`) records the interrupt and raises KeyboardInterrupt,
which unwinds the code in flight (a temp file being written is removed); the command's top
level (`fit.cli`) then calls `leave`: the registered cleanups run (`on_interrupt`: Ray cancels
its tasks), the one line is printed and `os._exit(130)` ends the process without the
interpreter's teardown. A swallowed interrupt reaches `leave` through `sys.unraisablehook`,
one turned into another error through `interrupted()`, and a watcher thread ends the process
when the main thread is held in native code (a render, a compile) or has not left shortly
after the signal. Outputs are written inside `deferred()` sections, where an interrupt waits
for the section's end, so a set of outputs is written whole or not at all.

Only the commands, run as the process's own command, install the handler (`fit.cli`); library
calls (and a CLI entry called in process with explicit arguments) keep Python's behaviour.

`HDAO_TEST_INTERRUPT_AT=STAGE` is for tests only: on entering the named stage (`stage`), the
process sends itself a real SIGINT, so tests interrupt at a named moment instead of after a
guessed delay.
"""

from __future__ import annotations

import contextlib
import gc
import os
import signal
import sys
import threading
from collections.abc import Callable, Iterator

__all__ = ["TEST_STAGE_ENV", "deferred", "install", "on_interrupt", "stage", "test_hooks"]

#: Test-only: the stage at which the process interrupts itself (see `stage`).
TEST_STAGE_ENV = "HDAO_TEST_INTERRUPT_AT"

#: Exit code of an interrupted command (128 + SIGINT, as a shell reports it).
INTERRUPTED = 130

#: Seconds the watcher gives the main thread to leave after a signal before it ends the
#: process itself (a main thread in native code runs no Python handler until the call returns).
WATCHER_GRACE_S = 2.0

#: Seconds the cleanups may take before the process ends regardless.
CLEANUP_TIMEOUT_S = 5.0


class _State:
    prog: str | None = None
    depth = 0  # nesting of deferred() sections
    pending = False  # an interrupt arrived inside a deferred section
    interrupted = False
    cleanups: list[Callable[[], None]] = []
    exit_lock = threading.Lock()
    handler: Callable[..., None] | None = None


def leave() -> None:
    """End an interrupted command: run the cleanups (at most `CLEANUP_TIMEOUT_S`), print the
    one line and leave with exit code 130, without the interpreter's teardown."""
    if not _State.exit_lock.acquire(blocking=False):
        return  # another thread is leaving already
    with contextlib.suppress(BaseException):
        print(f"{_State.prog}: interrupted", file=sys.stderr, flush=True)

    def run() -> None:
        for fn in reversed(_State.cleanups):
            with contextlib.suppress(BaseException):
                fn()

    worker = threading.Thread(target=run, name="interrupt-cleanup", daemon=True)
    worker.start()
    worker.join(CLEANUP_TIMEOUT_S)
    with contextlib.suppress(BaseException):
        sys.stdout.flush()
    os._exit(INTERRUPTED)


def interrupted() -> bool:
    """Whether this command has been interrupted (an exception seen after it is its echo)."""
    return _State.interrupted


def _handler(signum, frame) -> None:
    del signum, frame
    _State.interrupted = True
    if _State.depth:
        _State.pending = True
        return
    raise KeyboardInterrupt


def _unraisable(hook):
    def unraisable(info) -> None:
        if _State.interrupted:  # an interrupt (or its echo) raised where Python ignores errors
            leave()
        hook(info)

    return unraisable


def _watch(read_fd: int) -> None:
    """Wakes on the byte the C-level handler writes for every signal, so it also sees one that
    arrives while the main thread is inside native code."""
    while True:
        try:
            data = os.read(read_fd, 64)
        except OSError:
            return
        if signal.SIGINT not in data:
            continue
        threading.Event().wait(WATCHER_GRACE_S)  # the main thread normally leaves first
        while _State.depth:  # a deferred section ends in `leave` itself
            threading.Event().wait(0.05)
        _State.interrupted = True
        leave()


def install(prog: str) -> None:
    """Make every later SIGINT end this process with exit code 130 and one line, ``prog:
    interrupted``. Call it first thing in a command's main, from the main thread."""
    _State.prog = prog
    _State.handler = _handler
    signal.signal(signal.SIGINT, _handler)
    sys.unraisablehook = _unraisable(sys.unraisablehook)
    read_fd, write_fd = os.pipe()
    os.set_blocking(write_fd, False)
    signal.set_wakeup_fd(write_fd, warn_on_full_buffer=False)
    threading.Thread(target=_watch, args=(read_fd,), name="sigint-watcher", daemon=True).start()


def reinstall() -> None:
    """Put the command's handler back after a library replaced it (Ray's init may)."""
    if _State.handler is not None and signal.getsignal(signal.SIGINT) is not _State.handler:
        signal.signal(signal.SIGINT, _State.handler)


def installed() -> bool:
    return _State.prog is not None


def on_interrupt(fn: Callable[[], None]) -> Callable[[], None]:
    """Register ``fn`` to run before an interrupted process ends (most recent first); returns
    the function that unregisters it. A no-op list when no handler is installed."""
    _State.cleanups.append(fn)

    def remove() -> None:
        with contextlib.suppress(ValueError):
            _State.cleanups.remove(fn)

    return remove


@contextlib.contextmanager
def deferred() -> Iterator[None]:
    """A section an interrupt does not cut (writing outputs): one that arrives inside waits
    for its end, then ends the process."""
    _State.depth += 1
    try:
        yield
    finally:
        _State.depth -= 1
        if not _State.depth and _State.pending and installed():
            leave()


def stage(name: str) -> None:
    """Mark entering the stage ``name``; with ``HDAO_TEST_INTERRUPT_AT=name`` (tests only),
    the process sends itself SIGINT here."""
    if os.environ.get(TEST_STAGE_ENV) == name:
        os.kill(os.getpid(), signal.SIGINT)


def test_hooks() -> None:
    """Two stages inside other code (tests only, with JAX loaded): ``compile``, SIGINT from
    inside JAX's first compilation (its lowering, in JAX's own stack); ``gc``, SIGINT inside
    the first garbage collection, just before JAX's collector callback runs."""
    want = os.environ.get(TEST_STAGE_ENV)
    if want == "compile":
        import jax.monitoring

        def on_event(event: str, duration: float, **kwargs) -> None:
            del duration, kwargs
            if event.endswith("/jaxpr_to_mlir_module_duration"):
                stage("compile")

        jax.monitoring.register_event_duration_secs_listener(on_event)
    elif want == "gc":
        def on_gc(phase: str, info: dict) -> None:
            del info
            if phase == "start":
                stage("gc")

        gc.callbacks.insert(0, on_gc)
