"""A Ctrl-C that Python drops (raised inside a ``__del__`` or a weakref callback, printed as
"Exception ignored") still stops a query's wait once :func:`interrupts.install` handles SIGINT."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import pytest

DROPPED_THEN_QUERY = textwrap.dedent("""
    import os, signal, sys, time
    from irpo_data.base import interrupts
    from irpo_data.base.sandbox import QueryLimits, run_apart

    if sys.argv[1] == "installed":
        interrupts.install()
    else:  # Python's own (a parent that ignores SIGINT, as a test runner may, passes SIG_IGN on)
        signal.signal(signal.SIGINT, signal.default_int_handler)

    class Dropper:
        def __del__(self):  # the signal is handled here, and its KeyboardInterrupt dropped
            os.kill(os.getpid(), signal.SIGINT)
            for _ in range(100_000):
                pass

    Dropper()
    print("dropped", file=sys.stderr, flush=True)
    started = time.monotonic()
    try:
        run_apart(lambda warn: time.sleep(3) or "finished", QueryLimits(timeout_s=60))
    except KeyboardInterrupt:
        print(f"stopped after {time.monotonic() - started:.2f}", flush=True)
    else:
        print("ran to its end", flush=True)
""")


def _run(mode: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", DROPPED_THEN_QUERY, mode], capture_output=True,
                          text=True, timeout=60, env={**os.environ, "PYTHONPATH": os.getcwd()})


@pytest.mark.skipif(not hasattr(os, "fork"), reason="run_apart forks")
def test_python_drops_a_ctrl_c_raised_in_a_del_and_the_query_runs_on():
    done = _run("python's handler")
    assert "Exception ignored" in done.stderr and "KeyboardInterrupt" in done.stderr
    assert done.stdout.strip() == "ran to its end", done.stderr


@pytest.mark.skipif(not hasattr(os, "fork"), reason="run_apart forks")
def test_a_dropped_ctrl_c_stops_the_query_s_wait_once_installed():
    done = _run("installed")
    assert "Exception ignored" in done.stderr, done.stderr
    line = done.stdout.strip()
    assert line.startswith("stopped after "), (line, done.stderr)
    assert float(line.split()[-1]) < 1.0  # the 3 s job was not waited for


def test_without_a_ctrl_c_nothing_is_raised():
    from irpo_data.base import interrupts

    assert not interrupts.interrupted()
    interrupts.raise_if_interrupted()
