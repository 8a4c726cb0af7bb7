"""CLI start-up against Minari's (slow-ish; not in CI): each command as a whole process, best of
``--repeat`` runs, as a ratio to ``minari list local`` measured in the same run.

    python bench/startup.py [--repeat 7]

Targets: ``irpo-data --help`` and ``irpo-data list`` <= 0.7x, ``irpo-data sql "select 1"`` <= 1.0x.
The store is a fresh one in a temporary folder with one small version (what ``list`` lists).
Both tools run with their bytecode cached, as installed packages do: with
``PYTHONDONTWRITEBYTECODE`` set, an editable install recompiles this project's modules at every
start while Minari's come precompiled from pip, which measures the compiler, not the tool.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

TARGETS = {"--help": 0.7, "list": 0.7, "sql": 1.0}


def best_of(argv: list[str], repeat: int, env: dict[str, str]) -> float:
    """The best of ``repeat`` timed runs, after one untimed run that writes the bytecode caches
    (an installed package has them; a source tree gets them on its first run)."""
    subprocess.run(argv, env=env, capture_output=True, check=True)
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        subprocess.run(argv, env=env, capture_output=True, check=True)
        times.append(time.perf_counter() - start)
    return min(times)


def _script(name: str) -> str:
    """The console script beside this interpreter (not a shell shim in front of it)."""
    import shutil

    here = Path(sys.executable).parent / name
    return str(here) if here.is_file() else (shutil.which(name) or name)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=7,
                        help="timed runs of each command after an untimed one; the best counts "
                        "(default: %(default)s)")
    args = parser.parse_args()
    root = Path(tempfile.mkdtemp(prefix="irpo-startup-"))
    env = {**os.environ, "IRPO_STORE": str(root / "store"),
           "MINARI_DATASETS_PATH": str(root / "minari")}
    env.pop("PYTHONDONTWRITEBYTECODE", None)  # else only this project's modules are compiled
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    import irpo_data
    from tests.factories import reach_version

    reach_version(irpo_data.init_store(root / "store"), [(1, 5), (2, 6)])
    cli, minari = [_script("irpo-data")], [_script("minari")]  # the installed console scripts
    base = best_of(minari + ["list", "local"], args.repeat, env)
    runs = {"--help": cli + ["--help"], "list": cli + ["list"],
            "sql": cli + ["sql", "select 1"]}
    print(f"start-up, best of {args.repeat}, as a ratio to `minari list local` in this run")
    for label, argv in runs.items():
        ratio = best_of(argv, args.repeat, env) / base
        verdict = "ok" if ratio <= TARGETS[label] else "over"
        print(f"  irpo-data {label:7s} {ratio:5.2f}x   (target <= {TARGETS[label]}x: {verdict})")


if __name__ == "__main__":
    main()
