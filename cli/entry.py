"""The ``irpo-data`` entry point. Ctrl-C while the CLI is still importing (before any command
began) is one line and exit code 130, as it is during a command (:func:`irpo_cli.app.main`),
not a traceback from inside an import."""

from __future__ import annotations

import sys


def main() -> None:
    try:
        from irpo_cli import app
    except KeyboardInterrupt:
        sys.stderr.write("interrupted before the command began; nothing was changed\n")
        raise SystemExit(130) from None
    app.main()
