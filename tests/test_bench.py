"""The benchmarks keep working as the code moves under them: every script in bench/ imports and
explains itself, the quick ones run end to end at a tiny scale, and the training ones (slow) run
one tiny budget each. Their figures are not checked here (timings on a shared machine are noise);
that they run, print their ratios and leave bench/results/ alone is."""

from __future__ import annotations

import argparse
import re
import runpy
import subprocess
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parent.parent / "bench"
SCRIPTS = sorted(p.name for p in BENCH.glob("*.py") if not p.name.startswith("_"))


def test_the_bench_folder_holds_the_scripts():
    assert {"boost.py", "reproduce_reach.py", "reach_controls.py", "ppo_speed.py"} <= set(SCRIPTS)


@pytest.mark.parametrize("script", SCRIPTS)
def test_every_bench_script_imports_and_explains_itself(script, monkeypatch, capsys):
    monkeypatch.syspath_prepend(str(BENCH))
    monkeypatch.setattr(sys, "argv", [script, "--help"])
    with pytest.raises(SystemExit) as stop:
        runpy.run_path(str(BENCH / script), run_name="__main__")
    assert stop.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith("usage:") and len(out.splitlines()) > 2


class _Parsed(Exception):
    """Raised in place of ``parse_args``: the script's parser is caught before the script runs."""


@pytest.mark.parametrize("script", SCRIPTS)
def test_every_bench_option_has_help(script, monkeypatch):
    parsers: list[argparse.ArgumentParser] = []

    def caught(self, *args, **kwargs):
        parsers.append(self)
        raise _Parsed

    monkeypatch.setattr(argparse.ArgumentParser, "parse_args", caught)
    monkeypatch.syspath_prepend(str(BENCH))
    monkeypatch.setattr(sys, "argv", [str(BENCH / script)])
    with pytest.raises(_Parsed):
        runpy.run_path(str(BENCH / script), run_name="__main__")
    (parser,) = parsers
    missing = [action.option_strings[-1] if action.option_strings else action.dest
               for action in parser._actions
               if not isinstance(action, argparse._HelpAction)
               and (not (action.help or "").strip() or action.help == argparse.SUPPRESS)]
    assert not missing, f"bench/{script}: no help= for {', '.join(missing)}"


def run_bench(script: str, *args: str, timeout: int = 300) -> str:
    """Run ``bench/script`` with ``args`` as a user would; its stdout (fails on a non-zero exit)."""
    results = sorted((BENCH / "results").iterdir())
    done = subprocess.run([sys.executable, str(BENCH / script), *args], capture_output=True,
                          text=True, timeout=timeout, cwd=BENCH.parent)
    assert done.returncode == 0, done.stderr[-2000:]
    assert sorted((BENCH / "results").iterdir()) == results  # nothing written there
    return done.stdout


QUICK = {
    "boost.py": (("--scale", "0.001", "--minari-scale", "0.001"),
                 "plain-Python operator + write / boost"),
    "load.py": (("--steps", "2000", "--episode-len", "100", "--repeat", "1"), "a warm read"),
    "import.py": (("--steps", "2000", "--episode-len", "100", "--arrow-steps", "1000",
                   "--repeat", "1"), "Minari's reading"),
    "demonstrators.py": (("--cells", "2",), "success"),
    "rollout.py": (("--goals", "2",), "x raw"),
    "env_speed.py": (("--steps", "30", "--rounds", "2"), "env / bare these allow"),
    "s3_store.py": (("--scale", "0.002", "--million-episodes", "20"), "the local speed"),
}


@pytest.mark.parametrize("script", sorted(QUICK))
def test_quick_benches_run_at_a_tiny_scale(script):
    args, printed = QUICK[script]
    assert printed in run_bench(script, *args)


@pytest.mark.slow
def test_reach_reproduction_runs_a_tiny_budget(tmp_path):
    out = run_bench("reproduce_reach.py", "--goals", "sample:8", "--ppo-steps", "4096",
                    "--select-every", "0", "--workers", "1", "--envs", "2",
                    "--env-processes", "1", "--json", str(tmp_path / "r.json"), timeout=900)
    assert "IRPO π_2*" in out and (tmp_path / "r.json").is_file()


@pytest.mark.slow
def test_attitude_reproduction_runs_a_tiny_budget(tmp_path):
    store, result = str(tmp_path / "store"), str(tmp_path / "a.json")
    out = run_bench("reproduce_attitude.py", "--goals", "sample:8", "--ppo-steps", "8192",
                    "--value-warmup", "0", "--iterations", "1", "--select-every", "4096",
                    "--select-cells", "4", "--store", store, "--json", result, timeout=1200)
    assert "fixed KL, same PPO steps" in out and (tmp_path / "a.json").is_file()
    png = tmp_path / "arms.png"
    out = run_bench("reproduce_attitude.py", "--compare", result, result, "--store", store,
                    "--plot", str(png))
    assert "fixed KL, same PPO steps" in out and png.stat().st_size > 10_000


@pytest.mark.slow
def test_bc_on_one_s_own_pendulum_demos_reaches_the_bound():
    """BC on 50 demos of a noisy swing-up heuristic, its card derived from the env: at least
    0.8 of the demos' return, normalised between a random policy (0) and the demos (1)."""
    out = run_bench("own_data_bc.py", "--envs", "Pendulum-v1", "--no-before", timeout=1800)
    score = float(re.search(r"^score Pendulum-v1: (-?[\d.]+)$", out, re.M).group(1))
    assert score >= 0.8, out


@pytest.mark.parametrize("script, args, refusal", [
    ("reproduce_attitude.py", ("--plot", "a.png"), "--plot and --fixed-store go with --compare"),
    ("reproduce_attitude.py", ("--compare", "{fixed}", "{fixed}", "--fixed-store", "y"),
     "give --plot"),
    ("reproduce_attitude.py", ("--compare", "{missing}", "{fixed}"),
     "not a results file of this bench"),
    ("reproduce_attitude.py", ("--compare", "{fixed}", "{fixed}"),
     "holds no irpo arm (run it with --part irpo)"),
    ("reproduce_reach.py", ("--compare", "{fixed_arm}", "{fixed_arm}"), "holds no irpo arm"),
    ("reproduce_reach.py", ("--compare", "{missing}", "{fixed_arm}"), "not a results file"),
    ("reproduce_attitude.py", ("--compare", "{irpo_part}", "{fixed}"),
     "its irpo arm has no run, bc, records, args (damaged?)"),
])
def test_a_comparison_refuses_what_it_cannot_read(tmp_path, script, args, refusal):
    fixed, fixed_arm = tmp_path / "fixed.json", tmp_path / "fixed_arm.json"
    irpo_part = tmp_path / "irpo_part.json"
    fixed.write_text('{"irpo": null, "fixed": {"part": "fixed", "metrics": {}}}')
    fixed_arm.write_text('{"part": "fixed", "metrics": {}}')
    irpo_part.write_text('{"part": "irpo"}')
    paths = {"fixed": str(fixed), "fixed_arm": str(fixed_arm), "irpo_part": str(irpo_part),
             "missing": str(tmp_path / "none.json")}
    done = subprocess.run([sys.executable, str(BENCH / script), "--store",
                           str(tmp_path / "store"), *(a.format(**paths) for a in args)],
                          capture_output=True, text=True, cwd=BENCH.parent)
    assert done.returncode == 2 and refusal in done.stderr
    assert not (tmp_path / "store").exists()


@pytest.mark.slow
def test_ppo_speed_prints_its_ratios_at_a_tiny_budget():
    out = run_bench("ppo_speed.py", "--steps", "2048", "--layouts", "1x1", "8x2:sb3", "8x2",
                    "--bare", "2", "--stepping", "--repeats", "1", "--interleave", "2")
    assert "training 8x2 / bare" in out and "training 8x2:sb3 / bare" in out
    assert "stepping 8x2 alone" in out and "ceiling, a rollout at the bare rate" in out
    assert "grouped / SB3's rollout, 8x2, paired by repeat" in out
    assert "interleaved, 8x2 / bare, 2 chunks of 2048 steps: median" in out
    assert "interleaved, 8x2:sb3 / bare, 2 chunks of 2048 steps: median" in out


@pytest.mark.parametrize("args", [("--update-threads", "0"), ("--interleave", "-1"),
                                  ("--repeats", "0"), ("--steps", "1024")])
def test_ppo_speed_refuses_a_setting_that_measures_nothing_in_one_line(args):
    done = subprocess.run([sys.executable, str(BENCH / "ppo_speed.py"), *args],
                          capture_output=True, text=True, cwd=BENCH.parent, timeout=120)
    assert done.returncode == 2 and "Traceback" not in done.stderr
    assert "--update-threads must be >= 1, --interleave >= 0" in done.stderr.splitlines()[-1]


def test_the_fixed_arm_evaluates_on_the_runs_own_seed(tmp_path, monkeypatch):
    """The fixed arm draws D_0, trains and evaluates on the cells of ``--seed``, as the IRPO arm
    does: a ``sample:N`` evaluated with another seed would score other cells."""
    from irpo_data.base.errors import PolicyNotFound, VersionNotFound
    from irpo_train.loop import train
    from irpo_train.studies import sweep

    monkeypatch.syspath_prepend(str(BENCH))
    import reproduce_reach as bench

    seen: dict[str, int] = {}

    class Policies:
        def get(self, name):
            raise PolicyNotFound(f"no policy {name!r}")

    class Store:
        root, policies = tmp_path, Policies()

        def get(self, name):
            raise VersionNotFound(f"no version {name!r}")

    def record(store, task, spec, goals, *, seed, **_):
        seen["demos"] = seed
        return argparse.Namespace(id="d0" * 6), None

    def train_ppo_from(store, bc, task, **kwargs):
        seen["ppo"] = kwargs["seed"]
        return argparse.Namespace(id="pi" * 6, card={})

    def evaluate_policy(store, policy, task, goals, *, seed, **_):
        seen["eval"] = seed
        return {}

    monkeypatch.setattr(sweep, "record", record)  # where the library's fixed arm finds them
    monkeypatch.setattr(train, "train_bc_on", lambda *a, **k: argparse.Namespace(id="bc" * 6))
    monkeypatch.setattr(train, "train_ppo_from", train_ppo_from)
    monkeypatch.setattr(train, "evaluate_policy", evaluate_policy)
    args = argparse.Namespace(goals="sample:8", ppo_steps=4096, iterations=2, lam=0.1,
                              ppo_lr=None, preset=None, value_warmup=0, envs=None,
                              env_processes=None, select_every=0, log_std_floor=None, seed=3,
                              workers=1)
    arm = bench.fixed_arm(Store(), args)
    assert arm["policy"] == "pi" * 6
    assert seen == {"demos": 3, "ppo": 4, "eval": 3}


@pytest.mark.parametrize("args, refusal", [(("--steps", "0"), "--steps and --rounds must be >= 1"),
                                           (("--tasks", "reach,nope"), "unknown task(s) nope")])
def test_env_speed_refuses_what_it_cannot_measure_in_one_line(args, refusal):
    done = subprocess.run([sys.executable, str(BENCH / "env_speed.py"), *args],
                          capture_output=True, text=True, cwd=BENCH.parent, timeout=120)
    assert done.returncode == 2 and "Traceback" not in done.stderr
    assert refusal in done.stderr.splitlines()[-1]


def test_a_results_file_records_the_commit_it_ran_at(tmp_path, monkeypatch):
    """A reproduction's JSON names the code it ran: the checkout's HEAD, marked when a tracked
    file differs from it; no commit outside a git checkout."""
    monkeypatch.syspath_prepend(str(BENCH))
    import reproduce_reach as bench

    def git(*args: str) -> str:
        return subprocess.run(["git", "-C", str(tmp_path), *args], capture_output=True,
                              text=True, check=True).stdout.strip()

    assert bench.commit_of(tmp_path) is None
    git("init", "-q")
    (tmp_path / "a.txt").write_text("one\n")
    git("add", "a.txt")
    git("-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "one")
    head = git("rev-parse", "HEAD")
    assert bench.commit_of(tmp_path) == head
    (tmp_path / "b.txt").write_text("untracked\n")
    assert bench.commit_of(tmp_path) == head
    (tmp_path / "a.txt").write_text("two\n")
    assert bench.commit_of(tmp_path) == head + "+changes"
    facts = bench.run_facts(0.0)
    assert set(facts) == {"minutes", "commit"} and facts["minutes"] > 0
