"""What every command line shares: a parser whose usage errors are one line, the guard that
turns the project's errors into exit status 2, and argument types.

Each command's ``main`` lives beside what it runs (``platoon/agent/main.py``,
``platoon/sim/main.py``, ``platoon/v2v/pki.py``, ``platoon/v2v/router.py``); this module sits at
the bottom of the layers so that all of them can use it.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import signal
import sys
import threading
from collections.abc import Callable, Iterator
from typing import NoReturn

from platoon.errors import PlatoonError


class Parser(argparse.ArgumentParser):
    """argparse, but a usage error is one line on stderr and exit status 2."""

    def error(self, message: str) -> NoReturn:
        sys.stderr.write(f"{self.prog}: error: {message}\n")
        raise SystemExit(2)


def guarded(fn: Callable[[], int]) -> int:
    """Run a command's body: a :class:`PlatoonError` is one line on stderr and exit status 2,
    Ctrl-C is 130, a closed stdout (``| head``) is 141; never a traceback for any of them."""
    try:
        return fn()
    except PlatoonError as exc:
        sys.stderr.write(f"error: {exc}\n")
        return 2
    except KeyboardInterrupt:
        sys.stderr.write("interrupted\n")
        return 130
    except BrokenPipeError:
        # The reader of stdout went away: not an error of ours; point stdout at /dev/null so
        # that the interpreter's final flush stays quiet.
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 141  # 128 + SIGPIPE, as a shell reports it


def finite(text: str) -> float:
    """An argparse type: a finite float (``nan`` and ``inf`` are usage errors)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"not a finite number: {text!r}")
    return value


def finite_list(text: str) -> list[float]:
    """An argparse type: ``a,b,c``, finite floats, at least one."""
    try:
        values = [finite(x) for x in text.split(",") if x.strip()]
    except argparse.ArgumentTypeError as exc:
        raise argparse.ArgumentTypeError(f"{text!r}: {exc}") from None
    if not values:
        raise argparse.ArgumentTypeError(f"{text!r}: no numbers")
    return values


def integer(text: str) -> int:
    """An argparse type: a whole number (``8``; not ``8.0`` or ``eight``)."""
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None


@contextlib.contextmanager
def signals_deferred() -> Iterator[list[int]]:
    """SIGINT and SIGTERM wait until the block is done (a run folder being written is
    finished, never left half-written); the list says which arrived meanwhile. Outside the
    main thread (a run in a thread of a test or a service), where Python delivers no signal,
    it changes nothing."""
    got: list[int] = []
    if threading.current_thread() is not threading.main_thread():
        yield got
        return
    handlers = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    for sig in handlers:
        signal.signal(sig, lambda signum, _frame: got.append(signum))
    try:
        yield got
    finally:
        for sig, handler in handlers.items():
            signal.signal(sig, handler)


class StopOnce:
    """A SIGINT/SIGTERM handler for a long run: the first signal stops it (KeyboardInterrupt,
    as Ctrl-C); later ones are counted, not raised, so that stopping the agents and writing
    what ran are never cut short by a second Ctrl-C or a scheduler's repeated SIGTERM."""

    def __init__(self) -> None:
        self.count = 0

    def __call__(self, signum: int, _frame: object) -> None:
        self.count += 1
        if self.count == 1:
            raise KeyboardInterrupt

    def install(self) -> StopOnce:
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self)
        return self
