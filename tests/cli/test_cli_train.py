"""The training commands end to end on tiny budgets: demos -> BC -> PPO -> eval -> rollout."""

from __future__ import annotations

import json
import re

import pytest
from typer.testing import CliRunner

from irpo_cli.app import app
from tests.cli.test_cli import snapshot

runner = CliRunner()
GOALS = "keys:" + ",".join(str(k) for k in range(1000, 4096, 300))


def run(store, *args):
    return runner.invoke(app, [*args, "--store", str(store.root)])


def one_error_line(result, code: int, message: str) -> None:
    assert result.exit_code == code, result.output
    lines = [x for x in result.output.splitlines() if x.strip()]
    assert lines[-1].startswith("error: ") and message in lines[-1], lines
    assert "Traceback" not in result.output


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    import irpo_data

    store = irpo_data.init_store(tmp_path_factory.mktemp("train") / "store")
    out = run(store, "demos", "--task", "reach", "--goals", GOALS)
    assert out.exit_code == 0, out.output
    assert "tried 11 goals" in out.output
    out = run(store, "train", "bc", "--dataset", "v1", "--task", "reach", "--epochs", "20")
    assert out.exit_code == 0, out.output
    out = run(store, "train", "ppo", "--init", "pi1_0", "--task", "reach", "--lambda", "0.1",
              "--steps", "512", "--value-warmup", "256")
    assert out.exit_code == 0, out.output
    return store


def test_policies_are_shown_logged_tagged_and_queryable(trained):
    shown = json.loads(run(trained, "show", "pi1_star", "--format", "json").stdout)
    assert shown["kind"] == "policy" and shown["card"]["algo"] == "kl_ppo"
    lineage = json.loads(run(trained, "log", "pi1_star", "--format", "json").stdout)
    assert sorted(e["kind"] for e in lineage) == ["policy", "policy", "version"]
    assert run(trained, "tag", "pi1_star", "finetuned").exit_code == 0
    assert "finetuned" in trained.policies.get("pi1_star").names
    assert run(trained, "untag", "finetuned").exit_code == 0  # the fixture is shared
    rows = trained.sql("SELECT name, algo, dataset_name FROM policies ORDER BY created").to_pylist()
    assert rows[0] == {"name": "pi1_0", "algo": "bc", "dataset_name": "v1"}
    out = run(trained, "eval", "--policy", "pi1_0", "--goals", "keys:1,2", "--format", "json")
    got = json.loads(out.stdout)
    kept = trained.sql("SELECT * FROM evals WHERE policy_name = 'pi1_0' AND goals = 'keys:1,2'"
                       ).to_pylist()
    assert kept and kept[-1]["success_rate"] == got["success_rate"] and kept[-1]["seed"] == 0


def test_names_and_cards(trained):
    store = trained
    rows = json.loads(run(store, "policies", "--format", "json").output)
    by_name = {r["name"]: r for r in rows}
    assert set(by_name) == {"pi1_0", "pi1_star"}
    v1 = store.get("v1").id
    assert by_name["pi1_0"]["dataset"] == v1 and by_name["pi1_0"]["task"] == "reach"
    assert by_name["pi1_star"]["reference"] == by_name["pi1_0"]["id"]


def test_eval_json(trained):
    out = run(trained, "eval", "--policy", "pi1_0", "--goals", "keys:1000,1300",
              "--format", "json")
    assert out.exit_code == 0, out.output
    data = json.loads(out.output[out.output.index("{"):])
    for key in ("success_rate", "return_mean", "return_std", "length_mean", "episodes"):
        assert key in data
    assert data["tried"] == 2


def test_rollout_then_log_shows_the_policy(trained):
    out = run(trained, "rollout", "--policy", "pi1_0", "--goals", GOALS, "--keep", "all",
              "--name", "R")
    assert out.exit_code == 0, out.output
    log = json.loads(run(trained, "log", "R", "--format", "json").output)
    kinds = [(e["kind"], n) for e in log for n in e["names"]]
    assert ("policy", "pi1_0") in kinds and ("version", "v1") in kinds


@pytest.mark.slow  # the cycle's floor test records it in the default suite, at less cost
def test_ppo_with_a_log_std_floor_records_the_shift(trained):
    out = run(trained, "train", "ppo", "--init", "pi1_0", "--steps", "256", "--value-warmup",
              "0", "--log-std-floor", "0", "--name", "floored")
    assert out.exit_code == 0, out.output
    card = trained.policies.get("floored").card
    assert card["hyperparameters"]["log_std_floor"] == 0.0
    assert card["metrics"]["log_std_shift"] > 0


@pytest.mark.parametrize("args, code, message", [
    (("demos", "--task", "nope"), 7, "known tasks"),
    (("demos", "--task", "reach", "--goals", "keys:5000"), 6, "goal keys must be in"),
    (("train", "ppo", "--init", "pi1_0", "--lambda", "-1"), 6, "λ must be"),
    (("train", "bc", "--dataset", "v1", "--task", "attitude"), 5, "of task 'reach'"),
    (("train", "ppo", "--init", "pi1_0", "--task", "attitude"), 5, "trained for task"),
    (("eval", "--policy", "nobody"), 3, "no policy 'nobody'"),
    (("cycle", "--task", "reach", "--iterations", "0"), 6, "at least 1"),
    (("cycle", "--task", "reach", "--lambda", "0.1,,0.2"), 6, "has an empty item"),
    (("cycle", "--task", "reach", "--lambda", "0.1,"), 6, "has an empty item"),
    (("cycle", "--task", "reach", "--lambda", "0.1,abc"), 6, "numbers separated by commas"),
    (("cycle", "--task", "reach", "--select-every", "-1"), 6, "--select-every must be >= 0"),
    (("cycle", "--resume", "run-9"), 3, "no run 'run-9'"),
    (("cycle", "--task", "reach", "--log-std-floor", "nan"), 6, "log σ floor must be a finite"),
    (("train", "ppo", "--init", "pi1_0", "--log-std-floor", "inf"), 6, "log σ floor must be"),
    (("cycle", "--task", "attitude", "--from", "v1"), 5, "of task 'reach'"),
    (("train", "ppo", "--init", "pi1_0", "--preset", "paper", "--steps", "20000"), 6,
     "all value warm-up"),
    (("cycle", "--task", "reach", "--preset", "paper", "--ppo-steps", "2000",
      "--value-warmup", "2048"), 6, "all value warm-up"),
    (("train", "ppo", "--init", "pi1_0", "--preset", "nope"), 6, "no PPO preset 'nope'"),
    (("train", "ppo", "--init", "pi1_0", "--steps", "512", "--resume"), 6,
     "no checkpoint of this PPO run"),
    (("train", "ppo", "--init", "pi1_0", "--kl-reduction", "max"), 6, "unknown KL reduction"),
    (("train", "ppo", "--init", "pi1_0", "--envs", "2", "--env-processes", "3"), 6,
     "env_processes must be between 1 and n_envs"),
])
def test_training_errors(trained, args, code, message):
    before = snapshot(trained)
    one_error_line(run(trained, *args), code, message)
    assert snapshot(trained) == before


def test_the_ppo_card_records_the_preset_and_what_lambda_means(trained):
    card = trained.policies.get("pi1_star").card
    assert card["preset"] == "tuned" == card["hyperparameters"]["preset"]
    hp = card["hyperparameters"]
    assert (hp["n_envs"], hp["env_processes"], hp["batch_size"]) == (8, 2, 256)
    assert hp["normalize_reward"] and hp["warmup_mode"] == "separate"
    assert card["lambda"]["value"] == 0.1 and card["lambda"]["reduction"] == "mean"
    assert "per action dimension" in card["lambda"]["meaning"]
    # a separate warm-up of 256 steps is one rollout of 8 x 256, then 512 PPO steps: one more
    assert card["metrics"]["warmup_timesteps"] == 2048 and card["metrics"]["timesteps"] == 4096
    assert card["metrics"]["reward_normalization"]["gamma"] == 0.98
    assert not (trained.root / "checkpoints").exists() or not any(
        (trained.root / "checkpoints").iterdir())  # removed once the policy is committed


def test_ppo_help_shows_every_default():
    out = runner.invoke(app, ["train", "ppo", "--help"])
    assert out.exit_code == 0
    text = " ".join(line.strip("│ ") for line in out.output.splitlines())
    helps = {part.split()[0].split(",")[0]: part
             for part in re.split(r"\s--(?=[a-z,-]+\s+<)", text)[1:]}
    for flag in ("preset", "lambda", "steps", "value-warmup", "envs", "env-processes", "lr",
                 "checkpoint-every", "kl-reduction", "kl-schedule", "seed"):
        assert "default" in helps[flag], (flag, helps[flag])


def test_a_corrupt_policy_file(trained, tmp_path):
    import shutil

    record = trained.policies.get("pi1_0")
    copy = tmp_path / "backup"
    shutil.copytree(record.folder, copy)
    weights = record.folder / "weights.pt"
    weights.write_bytes(weights.read_bytes()[:200])
    try:
        one_error_line(run(trained, "eval", "--policy", "pi1_0", "--goals", "keys:1"), 10,
                       "corrupt")
        assert "weights.pt" in run(trained, "verify").output
    finally:
        shutil.rmtree(record.folder)
        shutil.copytree(copy, record.folder)


def test_another_policy_s_files_swapped_in_are_refused(trained, tmp_path):
    import shutil

    bc, star = trained.policies.get("pi1_0"), trained.policies.get("pi1_star")
    copy = tmp_path / "backup"
    shutil.copytree(bc.folder, copy)
    for name in ("weights.pt", "policy.json"):
        shutil.copy(star.folder / name, bc.folder / name)
    try:
        for args in (("eval", "--policy", "pi1_0", "--goals", "keys:1"),
                     ("rollout", "--policy", "pi1_0", "--goals", "keys:1"),
                     ("train", "ppo", "--init", "pi1_0", "--steps", "512",
                      "--value-warmup", "256")):
            one_error_line(run(trained, *args), 10, ".json does not match the sha256 its "
                           "card pins: the file is corrupt or was swapped")
    finally:
        shutil.rmtree(bc.folder)
        shutil.copytree(copy, bc.folder)


def test_verify_recomputes_a_policy_id_from_its_card(trained):
    record = trained.policies.get("pi1_star")
    card_path = record.folder / "card.json"
    original = card_path.read_text()
    assert run(trained, "verify").exit_code == 0
    card = json.loads(original)
    card["hyperparameters"]["kl_coef"] = 0.0  # an edited card no longer matches its id
    card_path.write_text(json.dumps(card))
    try:
        out = run(trained, "verify")
        assert out.exit_code != 0, out.output
        assert "card.json: its content does not hash to its id" in out.output, out.output
    finally:
        card_path.write_text(original)
    assert run(trained, "verify").exit_code == 0


def test_training_the_same_policy_again_adds_the_name_asked_for(trained):
    out = run(trained, "train", "bc", "--dataset", "v1", "--task", "reach", "--epochs", "20",
              "--name", "again")
    assert out.exit_code == 0, out.output
    first = trained.policies.get("pi1_0")
    assert "BC: 20/20 epochs" in out.output
    assert f"\nagain {first.id}" in out.output  # BC is deterministic: the same policy
    rows = json.loads(run(trained, "policies", "--format", "json").output)
    row = next(r for r in rows if r["id"] == first.id)
    assert row["names"] == ["again", "pi1_0"] and row["name"] == "again"


def test_cycle_then_report_as_table_json_and_plots(tmp_path):
    import irpo_data

    store = irpo_data.init_store(tmp_path / "store")
    out = run(store, "cycle", "--task", "reach", "--iterations", "1", "--goals",
              "keys:1000,1300,1600,1900", "--ppo-steps", "512", "--value-warmup", "256",
              "--bc-epochs", "2")
    assert out.exit_code == 0, out.output
    assert "run run-1 finished" in out.output
    records = json.loads(run(store, "report", "run-1", "--format", "json").output)
    assert [r["iteration"] for r in records] == [0, 1]
    assert records[1]["dataset"] in {v.id for v in store.list_versions()}
    table = run(store, "report", "run-1", "--plots", str(tmp_path / "plots"))
    assert table.exit_code == 0, table.output
    assert records[0]["dataset"][:8] in table.output and "…" not in table.output
    assert sorted(p.name for p in (tmp_path / "plots").iterdir()) == [
        ".irpo-data-output.json", "demos.png", "lineage.png", "policies.png"]  # and its mark
    _provenance_of_a_finished_cycle(store)


def _provenance_of_a_finished_cycle(store):
    runs = json.loads(run(store, "runs", "--format", "json").stdout)
    assert [(r["id"], r["status"], r["resume"]) for r in runs] == [("run-1", "finished", None)]
    shown = json.loads(run(store, "show", "run-1", "--format", "json").stdout)
    assert shown["kind"] == "run" and shown["config"]["task"] == "reach"
    steps = json.loads(run(store, "log", "run-1", "--format", "json").stdout)
    assert [s["kind"] for s in steps][:3] == ["demos", "bc", "ppo"]
    assert run(store, "tag", "run-1", "first").exit_code == 0
    assert json.loads(run(store, "runs", "--format", "json").stdout)[0]["names"] == ["first"]
    assert "is finished" in run(store, "cycle", "--resume", "first").output
    evals = json.loads(run(store, "sql", "SELECT policy_name, step, run, success_rate FROM evals "
                           "ORDER BY step", "--format", "json").stdout)
    assert [(e["policy_name"], e["step"], e["run"]) for e in evals] == [
        ("run-1-pi1_0", "eval_bc 1", "run-1"), ("run-1-pi1_star", "eval_ppo 1", "run-1")]
    hint = run(store, "sql", "SELECT count(*) FROM run-1-D0.episodes")
    assert hint.exit_code == 9 and 'quoted in SQL: "run-1-D0".episodes' in hint.output



@pytest.mark.slow  # a minute of PPO; resuming itself: test_checkpoint, Ctrl-C: test_cli_hostile
def test_ctrl_c_in_train_ppo_says_how_to_resume_and_resume_continues(trained):
    import os
    import signal
    import subprocess
    import sys
    import time

    # 8 checkpoints' worth of steps after the first: the signal lands in training even when a
    # loaded machine is slow to see that checkpoint
    args = ["train", "ppo", "--init", "pi1_0", "--preset", "paper", "--steps", "8192",
            "--value-warmup", "256", "--checkpoint-every", "1024", "--name", "resumed",
            "--store", str(trained.root)]
    checkpoints = trained.root / "checkpoints"

    def written_by_this_run() -> bool:  # committed: not the .tmp-… folder it is written in
        return any(not p.parent.name.startswith(".") for p in checkpoints.glob("*/state.json"))

    proc = subprocess.Popen([sys.executable, "-m", "irpo_cli.app", *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONPATH": os.getcwd()})
    deadline = time.monotonic() + 600
    while not written_by_this_run() and proc.poll() is None:
        assert time.monotonic() < deadline, "no checkpoint after 600 s"
        time.sleep(0.2)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "Traceback" not in err
    assert err.strip().splitlines()[-1].endswith("--resume"), err
    out = runner.invoke(app, [*args, "--resume"])
    assert out.exit_code == 0, out.output
    assert "resumed from the checkpoint at" in out.output
    assert trained.policies.get("resumed").card["metrics"]["timesteps"] == 8192


@pytest.mark.parametrize("args", [("policies",), ("eval", "--policy", "pi1_0", "--goals",
                                                  "keys:1,2")], ids=lambda a: a[0])
def test_training_commands_honour_each_format(trained, args, tmp_path):
    import csv
    import io

    import pyarrow.parquet as pq

    as_json = run(trained, *args, "--format", "json")
    assert as_json.exit_code == 0, as_json.output
    json.loads(as_json.stdout)  # progress went to stderr
    rows = list(csv.reader(io.StringIO(run(trained, *args, "--format", "csv").stdout)))
    assert len(rows) >= 2 and len({len(r) for r in rows}) == 1
    out = tmp_path / "x.parquet"
    assert run(trained, *args, "--format", "parquet", "--out", str(out)).exit_code == 0
    assert pq.read_table(out).num_rows >= 1


def test_progress_off_a_terminal_is_a_line_every_few_seconds(trained, monkeypatch):
    monkeypatch.setenv("IRPO_PROGRESS_EVERY", "0")
    out = run(trained, "eval", "--policy", "pi1_0", "--goals", "keys:1,2,3", "--format", "json")
    assert out.exit_code == 0, out.output
    lines = [x for x in out.stderr.splitlines() if x.startswith("eval: ")]
    assert lines and lines[-1].startswith("eval: 3/3 goals") and len(set(lines)) == len(lines)
    json.loads(out.stdout)


def test_rollout_and_eval_aim_at_goal_sets(trained):
    out = run(trained, "eval", "--policy", "pi1_0", "--goals", "worst:2:v1", "--format", "json")
    assert out.exit_code == 0, out.output
    assert json.loads(out.stdout)["tried"] == 2
    bad = run(trained, "rollout", "--policy", "pi1_0", "--goals", "worst:0:v1")
    one_error_line(bad, 6, "N >= 1")


@pytest.mark.parametrize("args, code, message", [
    (("rollout", "--policy", "pi1_0", "--goals", "keys:1", "--name", "v1"), 6,
     "v-names are given automatically"),
    (("train", "bc", "--dataset", "v1", "--name", "pi1_0"), 4, "already names"),
    (("train", "ppo", "--init", "pi1_0", "--steps", "512", "--value-warmup", "256",
      "--name", "pi1_0"), 4, "already names"),
    (("eval", "--policy", "pi1_0", "--goals", "keys:1", "--out", "/missing/x.csv"), 6,
     "the folder /missing does not exist"),
    (("eval", "--policy", "pi1_0", "--goals", "keys:1", "--workers", "100000"), 6,
     "--workers must be between 1 and"),
    (("train", "ppo", "--init", "pi1_0", "--envs", "100000", "--steps", "512",
      "--value-warmup", "256"), 6, "n_envs must be between 1 and 256, got 100000"),
    (("train", "bc", "--dataset", "v1", "--epochs", "0"), 6, "--epochs 0 trains nothing"),
    (("cycle", "--task", "reach", "--from", "v1", "--iterations", "1", "--goals", "keys:1",
      "--bc-epochs", "0"), 6, "--bc-epochs must be at least 1"),
    (("cycle", "--task", "reach", "--from", "v1", "--iterations", "1", "--goals", "keys:1",
      "--envs", "100000"), 6, "n_envs must be between 1 and 256"),
])
def test_a_command_refuses_its_settings_before_it_works(trained, args, code, message):
    out = run(trained, *args)
    one_error_line(out, code, message)
    assert "0/1 goals" not in out.output and "BC" not in out.output  # no work was started


@pytest.mark.parametrize("device, message", [("bogus", "unknown device 'bogus'"),
                                             ("cuda:0", "needs CUDA")])
def test_a_cycle_on_a_device_that_is_not_here_is_refused_before_its_run_is_recorded(
        trained, device, message):
    import torch as th

    if device.startswith("cuda") and th.cuda.is_available():
        pytest.skip("this machine has CUDA")
    runs = sorted((trained.root / "runs").glob("*.json"))
    out = run(trained, "cycle", "--task", "reach", "--from", "v1", "--iterations", "1",
              "--goals", "keys:1", "--device", device)
    one_error_line(out, 6, message)
    assert sorted((trained.root / "runs").glob("*.json")) == runs, "a run was recorded"


@pytest.mark.parametrize("seed", ["-1", "9223372036854775808"])
def test_a_seed_out_of_range_is_refused(trained, seed):
    out = run(trained, "eval", "--policy", "pi1_0", "--goals", "keys:1", "--seed", seed)
    assert out.exit_code == 2 and "Invalid value for '--seed'" in out.output


def test_a_policy_folder_copied_out_evaluates_without_the_store(trained, tmp_path):
    import shutil

    star = trained.policies.get("pi1_star")
    folder = tmp_path / "pi1_star"
    shutil.copytree(star.folder, folder)
    out = runner.invoke(app, ["eval", "--policy", str(folder), "--goals", "keys:1,2",
                              "--format", "json"])
    assert out.exit_code == 0, out.output
    assert json.loads(out.stdout)["policy"] == star.id
    inside = run(trained, "eval", "--policy", "pi1_star", "--goals", "keys:1,2", "--format",
                 "json")
    keys = ("success_rate", "return_mean", "length_mean")
    assert {k: json.loads(out.stdout)[k] for k in keys} == {
        k: json.loads(inside.stdout)[k] for k in keys}
    one_error_line(runner.invoke(app, ["eval", "--policy", str(tmp_path / "nope"), "--goals",
                                       "keys:1"]), 3, f"no policy folder {tmp_path / 'nope'}")
    (folder / "weights.pt").write_bytes((folder / "weights.pt").read_bytes()[:-8])
    one_error_line(runner.invoke(app, ["eval", "--policy", str(folder), "--goals", "keys:1"]),
                   10, "holds 8 bytes less than its policy.json records: the file is corrupt")


def test_a_rollout_of_content_already_in_the_store_says_so(trained):
    first = run(trained, "demos", "--task", "reach", "--goals", "keys:1000,1001")
    assert first.exit_code == 0, first.output
    again = run(trained, "demos", "--task", "reach", "--goals", "keys:1000,1001",
                "--name", "same_demos")
    assert again.exit_code == 0, again.output
    assert "already in the store as" in again.output and "same_demos" in again.output
    assert "nothing new written" in again.output


def test_eval_on_a_read_only_store_prints_its_metrics_and_warns(trained, monkeypatch):
    import errno

    import irpo_data.store

    def read_only(self, **kwargs):
        raise OSError(errno.EROFS, "Read-only file system")

    monkeypatch.setattr(irpo_data.store.Store, "record_eval", read_only)
    out = run(trained, "eval", "--policy", "pi1_0", "--goals", "keys:1", "--format", "json")
    assert out.exit_code == 0, out.output
    assert json.loads(out.stdout)["tried"] == 1
    assert "warning: the evaluation was not kept in the store (Read-only file system)" in (
        out.output)


def test_a_taken_name_is_refused_before_any_env_is_made(trained, monkeypatch):
    """A taken --name is refused up front: no env is made, no episode or epoch is run (where it
    was checked at the commit, the refusal came after the whole rollout or training)."""
    from irpo_train.loop import train as train_module
    from irpo_train.task.task import Task

    made: list[str] = []
    monkeypatch.setattr(Task, "make_env", lambda self, **kwargs: made.append(self.name))
    monkeypatch.setattr(train_module, "train_bc", lambda *a, **k: made.append("bc"))
    assert run(trained, "tag", "v1", "play").exit_code == 0
    try:
        for args in (("rollout", "--policy", "pi1_0", "--goals", "sample:6", "--name", "play"),
                     ("demos", "--task", "reach", "--goals", "sample:6", "--name", "play"),
                     ("train", "bc", "--dataset", "v1", "--name", "pi1_0")):
            one_error_line(run(trained, *args), 4, "already names")
    finally:
        assert run(trained, "untag", "play").exit_code == 0
    assert made == []


def test_a_policy_exported_for_sb3_reproduces_its_evaluation_in_a_fresh_process(trained,
                                                                                 tmp_path):
    import subprocess
    import sys
    import textwrap

    from irpo_train import load_policy

    keys = "3,50,700,2000"
    out = run(trained, "eval", "--policy", "pi1_star", "--goals", f"keys:{keys}", "--seed", "5",
              "--format", "json")
    stored = json.loads(out.stdout)
    assert run(trained, "export", "policy", "pi1_star", str(tmp_path / "pi.zip")).exit_code == 0
    card = json.loads((tmp_path / "pi.zip.card.json").read_text())
    assert card["id"] == stored["policy"]
    code = textwrap.dedent(f"""
        import json
        import gymnasium as gym
        import numpy as np
        from gymnasium.wrappers import FlattenObservation
        from stable_baselines3 import PPO
        import irpo_train.tasks  # registers irpo/Reach-v0
        from irpo_data.task.card import load_task

        model = PPO.load({str(tmp_path / "pi.zip")!r}, device="cpu")
        keys = [{keys}]
        centres = load_task("reach").grid.centers(np.array(keys))
        env = FlattenObservation(gym.make("irpo/Reach-v0"))
        successes, returns = [], []
        for key, goal in zip(keys, centres):
            obs, _ = env.reset(seed=5 + key, options={{"goal": goal.astype(np.float32)}})
            total, done = 0.0, False
            while not done:
                obs, reward, terminated, truncated, info = env.step(
                    model.predict(obs, deterministic=True)[0])
                total += reward
                done = terminated or truncated
            successes.append(bool(info["is_success"]))
            returns.append(total)
        print(json.dumps({{"success_rate": float(np.mean(successes)),
                          "return_mean": float(np.mean(returns))}}))
    """)
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=300, cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    fresh = json.loads(done.stdout.strip().splitlines()[-1])
    assert fresh["success_rate"] == stored["success_rate"]
    assert fresh["return_mean"] == pytest.approx(stored["return_mean"], abs=1e-6)
    loaded = load_policy("pi1_star", store=trained)  # acts on the env's own observations
    env = loaded.make_env()
    obs, _ = env.reset(seed=0)
    action, _ = loaded.predict(obs)
    assert loaded.env_id == "irpo/Reach-v0" and env.action_space.contains(action)
    env.close()


def test_eval_told_no_goals_runs_a_bounded_sample_of_a_large_grid_and_says_so(trained,
                                                                             monkeypatch):
    from irpo_train.loop import train as train_module
    from irpo_train.loop.train import default_eval_goals

    assert default_eval_goals("reach") == "sample:256"  # of 4,096 cells
    monkeypatch.setattr(train_module, "EVAL_GOALS", 12)  # the same rule, at a bound that is cheap
    out = run(trained, "eval", "--policy", "pi1_0", "--format", "json")
    got = json.loads(out.stdout)
    assert got["goals"] == "sample:12" and got["tried"] == 12  # not all 4,096 cells
    assert "eval on sample:12 of the grid's 4,096 cells (the default" in out.stderr


def test_training_can_be_watched_its_log_kept_and_its_curve_shown(trained, monkeypatch):
    from irpo_train.base.progress import ProgressCallback
    from irpo_train.loop.train import train_ppo_from

    shown: list[str] = []

    class Bar:
        def update(self, completed: int, info: str = "") -> None:
            shown.append(info)

        def close(self) -> None:
            pass

    rec = train_ppo_from(trained, "pi1_0", name="watched", total_timesteps=1024,
                         value_warmup_steps=256, select_every=256, select_goals="keys:1,2",
                         log="csv", callback=ProgressCallback(lambda total: Bar()))
    assert any(i.startswith("return ") and " success " in i and "kl_to_ref" in i for i in shown)
    header = (rec.folder / "progress.csv").read_text().splitlines()[0].split(",")
    assert {"select/return_mean", "select/success_rate", "train/kl_to_ref"} <= set(header)
    assert "progress.csv" in rec.card["files"]  # checksummed like the weights
    out = run(trained, "show", "watched", "--curve", "--format", "csv")
    rows = out.stdout.strip().splitlines()
    assert rows[0].startswith("timesteps,") and len(rows) - 1 == len(
        rec.card["selection"]["curve"])
    import importlib.util

    refused = [("xml", "--log takes csv, json, tensorboard")]
    if importlib.util.find_spec("tensorboard") is None:
        refused.append(("tensorboard", "needs the tensorboard package"))
    for bad, message in refused:
        out = run(trained, "train", "ppo", "--init", "pi1_0", "--steps", "512",
                  "--value-warmup", "256", "--log", bad)
        one_error_line(out, 6, message)
    one_error_line(run(trained, "show", "v1", "--curve"), 6, "'v1' is a version")


@pytest.mark.parametrize("args, message", [
    (("train", "ppo", "--init", "pi1_0", "--select-by", "speed"),
     "--select-by must be one of return, success, not 'speed'"),
    (("train", "ppo", "--init", "pi1_0", "--select-by", "success", "--select-every", "0"),
     "--select-every 0 turns off"),
    (("cycle", "--task", "reach", "--select-by", "length"), "--select-by must be one of"),
    (("cycle", "--task", "reach", "--select-by", "return", "--select-every", "0"),
     "--select-every 0 turns off"),
])
def test_a_selection_rank_that_is_not_one_or_has_no_selection_is_refused(trained, args, message):
    before = snapshot(trained)
    one_error_line(run(trained, *args), 6, message)
    assert snapshot(trained) == before


def test_select_by_reaches_the_policy_card(trained):
    out = run(trained, "train", "ppo", "--init", "pi1_0", "--steps", "768", "--value-warmup",
              "256", "--select-every", "256", "--select-goals", "keys:1,2", "--select-by",
              "success", "--name", "by_success")
    assert out.exit_code == 0, out.output
    selection = trained.policies.get("by_success").card["selection"]
    assert selection["rank"] == "success"
    best = max(selection["curve"], key=lambda p: (p["success_rate"], p["return_mean"]))
    assert selection["chosen_timesteps"] == best["timesteps"]
