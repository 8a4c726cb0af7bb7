"""The wheel carries everything a user needs: built, installed without -e into a fresh
virtualenv, it runs a task from its own cards."""

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_the_wheel_installs_and_runs_demos_from_its_own_cards(tmp_path):
    dist = tmp_path / "dist"
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation",
                    "-w", str(dist), str(ROOT)], check=True, capture_output=True)
    (wheel,) = dist.glob("irpo_data-*.whl")
    venv = tmp_path / "venv"
    # the dependencies come from this interpreter's site-packages; irpo-data only from the wheel
    subprocess.run([sys.executable, "-m", "venv", "--system-site-packages", str(venv)],
                   check=True)
    python = venv / "bin" / "python"
    subprocess.run([str(python), "-m", "pip", "install", "--no-deps", "--force-reinstall",
                    str(wheel)], check=True, capture_output=True)
    work = tmp_path / "elsewhere"
    work.mkdir()
    where = subprocess.run([str(python), "-c", "from irpo_data.task.card import cards_dir, "
                            "list_tasks; print(cards_dir()); print(list_tasks())"],
                           cwd=work, capture_output=True, text=True, check=True).stdout
    assert str(venv) in where.splitlines()[0] and "reach" in where
    cli = str(venv / "bin" / "irpo-data")
    subprocess.run([cli, "init", "--store", str(work / "store")], check=True, cwd=work)
    out = subprocess.run([cli, "demos", "--task", "reach",
                          "--goals", "sample:4", "--store", str(work / "store")],
                         cwd=work, capture_output=True, text=True)
    assert out.returncode == 0, out.stdout + out.stderr
    assert out.stdout.startswith("v1 ")
