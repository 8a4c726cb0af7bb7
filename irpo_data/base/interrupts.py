"""A Ctrl-C that is never lost.

CPython raises a SIGINT's KeyboardInterrupt in whatever Python frame runs when the signal is
handled. Where that frame is a ``__del__`` or a weakref callback (the import system's module
locks have one, so a Ctrl-C in the first second of a command can land there), the exception is
printed as "Exception ignored in …" and dropped, and the program goes on: a command would then
run its query or its training to the end. :func:`install` replaces the SIGINT handler by one
that notes each signal before it raises; long waits call :func:`raise_if_interrupted`, which
raises a KeyboardInterrupt once one was noted, so a dropped Ctrl-C stops the command at the
next wait instead. The CLI installs it; a library user who does not keeps Python's handler, and
:func:`raise_if_interrupted` does nothing.
"""

from __future__ import annotations

import signal
import threading
from types import FrameType

_noted = 0  # SIGINTs seen by the handler of install()


def _on_sigint(signum: int, frame: FrameType | None) -> None:
    global _noted
    _noted += 1
    raise KeyboardInterrupt


def install() -> None:
    """Handle SIGINT as Python does (a KeyboardInterrupt), noting it for
    :func:`raise_if_interrupted`. Only the main thread can set it; elsewhere nothing changes."""
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, _on_sigint)


def interrupted() -> bool:
    """Whether a Ctrl-C reached the handler of :func:`install` in this process."""
    return _noted > 0


def raise_if_interrupted() -> None:
    """Raise KeyboardInterrupt if a Ctrl-C was noted: one that was dropped where it was raised
    stops the program here."""
    if _noted:
        raise KeyboardInterrupt
