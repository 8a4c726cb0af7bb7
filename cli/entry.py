"""The ``irpo-data`` entry point. Ctrl-C while the CLI is still importing (before any command
began) is one line and exit code 130, as it is during a command (:func:`irpo_cli.app.main`),
not a traceback from inside an import; one that Python drops (raised in a cleanup callback) still
stops the command (:mod:`irpo_data.base.interrupts`)."""

from __future__ import annotations

import sys

from irpo_data.base import interrupts


def main() -> None:
    interrupts.install()  # first: a Ctrl-C that an import's cleanup drops is not lost
    try:
        from irpo_cli import app
    except BaseException as stop:  # a Ctrl-C mid-import can surface as another error
        if not isinstance(stop, KeyboardInterrupt) and not interrupts.interrupted():
            raise
        sys.stderr.write("interrupted before the command began; nothing was changed\n")
        raise SystemExit(130) from None
    app.main()


if __name__ == "__main__":
    main()
