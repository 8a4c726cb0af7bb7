"""Silence what native libraries print on the process's own stdout/stderr (PyBullet prints its
build time on import and its connection options on connect), which Python cannot redirect."""

from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Iterator


@contextlib.contextmanager
def native_output_silenced() -> Iterator[None]:
    """Point file descriptors 1 and 2 at /dev/null for the block; Python exceptions still rise."""
    streams = [s for s in (sys.stdout, sys.stderr) if hasattr(s, "fileno")]
    try:
        fds = [s.fileno() for s in streams]
    except (OSError, ValueError):  # a captured stream without a descriptor: nothing to silence
        yield
        return
    for s in streams:
        s.flush()
    saved = [os.dup(fd) for fd in fds]
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        for fd in fds:
            os.dup2(devnull, fd)
        yield
    finally:
        for fd, keep in zip(fds, saved, strict=True):
            os.dup2(keep, fd)
            os.close(keep)
        os.close(devnull)
