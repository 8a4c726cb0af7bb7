"""Ray on a two-node cluster (``ray.cluster_utils.Cluster``, 1 CPU per node) joined through
``RAY_ADDRESS``: the project's code shipped to the nodes, rollouts as tasks, KL-PPO's env groups
as actors (the numbers of local process groups), a killed actor and the run's resume, a sweep.

The cluster's nodes start without the project on their path: what the workers import comes
with the job (``py_modules``). Drivers other than this process run from a folder outside the
checkout, as on a machine that is not a node."""

from __future__ import annotations

import hashlib
import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch as th
from typer.testing import CliRunner

from irpo_cli.app import app

ray = pytest.importorskip("ray")

ROOT = Path(__file__).resolve().parents[3]
GOALS = "keys:" + ",".join(str(k) for k in range(1000, 4096, 300))
runner = CliRunner()


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    """Two nodes of one CPU each, started without PYTHONPATH, and this process joined to them
    through RAY_ADDRESS (as a command joins a cluster)."""
    from ray.cluster_utils import Cluster

    from irpo_train.envs import ray_cluster

    assert not ray.is_initialized(), "another test left Ray running"
    with pytest.MonkeyPatch.context() as mp:
        mp.delenv("PYTHONPATH", raising=False)  # the nodes find the project only in the job
        mp.chdir(tmp_path_factory.mktemp("nodes"))
        bare = {"PYTHONPATH": ""}
        nodes = Cluster(initialize_head=True, head_node_args={
            "num_cpus": 1, "include_dashboard": False, "env_vars": bare})
        nodes.add_node(num_cpus=1, env_vars=bare)
    try:
        with pytest.MonkeyPatch.context() as mp:
            mp.setenv("RAY_ADDRESS", nodes.address)
            ray_cluster.connect()
            yield nodes
    finally:
        ray.shutdown()
        nodes.shutdown()


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A store with D_E on 11 goals of Reach and its BC policy pi1_0."""
    import irpo_data

    store = irpo_data.init_store(tmp_path_factory.mktemp("ray") / "store")
    for args in (("demos", "--task", "reach", "--goals", GOALS),
                 ("train", "bc", "--dataset", "v1", "--task", "reach", "--epochs", "20")):
        out = runner.invoke(app, [*args, "--store", str(store.root)])
        assert out.exit_code == 0, out.output
    return store


def command(args: list[str], address: str, cwd: Path, **popen) -> subprocess.Popen:
    """``irpo-data ARGS`` in a process of its own, RAY_ADDRESS set, run from ``cwd``."""
    env = {**os.environ, "PYTHONPATH": str(ROOT), "RAY_ADDRESS": address}
    return subprocess.Popen([sys.executable, "-m", "irpo_cli.app", *args], cwd=cwd, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **popen)


def finished(args: list[str], address: str, cwd: Path, timeout: int = 300):
    proc = command(args, address, cwd)
    out, err = proc.communicate(timeout=timeout)
    return proc.returncode, out, err


def one_error_line(err: str, code: int, rc: int, message: str) -> str:
    assert rc == code, err
    assert "Traceback" not in err, err
    last = err.strip().splitlines()[-1]
    assert last.startswith("error: ") and message in last, err
    return last


def test_the_nodes_run_this_checkouts_code_shipped_with_the_job(cluster, tmp_path):
    script = ("import hashlib, irpo_train.envs.ray_envs as m\n"
              "from irpo_train.envs import ray_cluster\n"
              "ray = ray_cluster.connect()\n"
              "def where():\n"
              "    import hashlib, irpo_train.envs.ray_envs as m\n"
              "    return m.__file__, hashlib.sha256(open(m.__file__, 'rb').read()).hexdigest()\n"
              "task = ray.remote(num_cpus=1)(where).options(scheduling_strategy='SPREAD')\n"
              "print(repr(ray.get([task.remote() for _ in range(2)])))\n")
    env = {**os.environ, "PYTHONPATH": str(ROOT), "RAY_ADDRESS": cluster.address}
    out = subprocess.run([sys.executable, "-c", script], cwd=tmp_path, env=env, text=True,
                         capture_output=True, timeout=300)
    assert out.returncode == 0, out.stderr
    from irpo_train.envs import ray_envs

    mine = hashlib.sha256(Path(ray_envs.__file__).read_bytes()).hexdigest()
    for path, digest in eval(out.stdout.strip().splitlines()[-1]):  # noqa: S307 - our output
        assert "py_modules_files" in path and str(ROOT) not in path, path
        assert digest == mine


def test_a_rollout_runs_as_tasks_on_the_cluster_that_RAY_ADDRESS_names(cluster, tmp_path):
    import irpo_data

    here = irpo_data.init_store(tmp_path / "here")
    local = runner.invoke(app, ["demos", "--task", "reach", "--goals", GOALS, "--format",
                                "json", "--store", str(here.root)])
    assert local.exit_code == 0, local.output
    there = irpo_data.init_store(tmp_path / "there")
    rc, out, err = finished(["demos", "--task", "reach", "--goals", GOALS, "--executor", "ray",
                             "--workers", "2", "--format", "json", "--store", str(there.root)],
                            cluster.address, tmp_path)
    assert rc == 0, err
    assert json.loads(out)["id"] == json.loads(local.stdout)["id"]  # the same episodes


def _closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.parametrize("address, message", [
    ("garbage", "RAY_ADDRESS='garbage' is not a Ray address"),
    ("http://head:8265", "is not a Ray address"),
    ("head:99999", "is not a Ray address"),
    ("127.0.0.1:{closed}", "no Ray cluster answers at RAY_ADDRESS=127.0.0.1:"),
])
def test_a_bad_RAY_ADDRESS_is_one_line(address, message, tmp_path):
    import irpo_data

    address = address.format(closed=_closed_port())  # found here: the same test on every worker

    store = irpo_data.init_store(tmp_path / "store")
    rc, _, err = finished(["demos", "--task", "reach", "--goals", "keys:1", "--executor", "ray",
                           "--store", str(store.root)], address, tmp_path, timeout=120)
    one_error_line(err, 6, rc, message)
    assert not store.list_versions()


def _buffers(processes: int, executor: str) -> dict[str, np.ndarray]:
    """One update of KL-PPO on 4 Reach envs in ``processes`` groups: the rollout buffer, the
    returns and the weights after it."""
    from irpo_train.algos.kl_ppo import make_kl_ppo
    from irpo_train.envs.vec_env import make_training_env
    from irpo_train.task.ppo_config import KLPPOConfig
    from tests.irpo_train.policy.test_grouped_rollout import policy_of

    env = make_training_env("reach", 4, processes, normalize_reward=True, gamma=0.98,
                            executor=executor)
    try:
        config = KLPPOConfig(total_timesteps=128, value_warmup_steps=0, n_envs=4,
                             env_processes=processes, n_steps=32, batch_size=64, n_epochs=1,
                             use_sde=True, update_threads=2)
        model = make_kl_ppo(env, policy_of(env, True), config)
        model.learn(128)
        buffer = model.rollout_buffer
        out = {name: getattr(buffer, name).copy() for name in
               ("observations", "actions", "rewards", "values", "log_probs", "returns")}
        out["weights"] = th.cat([p.detach().flatten() for p in model.policy.parameters()]).numpy()
        if executor == "ray":
            out["nodes"] = np.array(len({node for node, _ in env.venv.nodes()}))
        return out
    finally:
        env.close()


def test_env_groups_as_actors_give_the_numbers_of_local_process_groups(cluster):
    local = _buffers(2, "local")
    for actors in (1, 2):
        remote = _buffers(actors, "ray")
        assert int(remote.pop("nodes")) == actors  # two actors: one on each node
        for name in local:
            assert np.array_equal(local[name], remote[name]), (actors, name)


def _busy(actor) -> bool:
    """Whether ``actor`` is in a call that takes over 20 ms: a rollout (its other calls answer
    in a few ms)."""
    probe = actor.node.remote()
    ready, _ = ray.wait([probe], timeout=0.02)
    return not ready


@pytest.mark.slow
def test_an_actor_killed_mid_rollout_ends_the_run_in_one_line_and_resume_continues(
        cluster, trained, tmp_path):
    args = ["train", "ppo", "--init", "pi1_0", "--preset", "paper", "--steps", "8192",
            "--value-warmup", "256", "--envs", "4", "--env-processes", "2",
            "--checkpoint-every", "1024", "--select-every", "0", "--executor", "ray",
            "--name", "killed", "--store", str(trained.root)]
    checkpoints = trained.root / "checkpoints"
    proc = command(args, cluster.address, tmp_path)
    deadline = time.monotonic() + 600
    killed = None
    while killed is None and proc.poll() is None:
        assert time.monotonic() < deadline, "no checkpoint and rollout after 600 s"
        saved = any(not p.parent.name.startswith(".") for p in checkpoints.glob("*/state.json"))
        names = [a["name"] for a in ray.util.list_named_actors(all_namespaces=True)
                 if a["namespace"] == "irpo" and a["name"].startswith(f"envs-{proc.pid}-")]
        if saved and len(names) == 2:
            actor = ray.get_actor(sorted(names)[1], namespace="irpo")
            if _busy(actor):
                ray.kill(actor)
                killed = sorted(names)[1]
        time.sleep(0.01)
    _, err = proc.communicate(timeout=120)
    assert killed is not None, err
    last = one_error_line(err, 13, proc.returncode, "the Ray actor of env group 1 (envs 2-3) "
                          "died")
    assert last.endswith("--resume") and "irpo-data train ppo --init pi1_0" in last, last
    assert "killed" not in trained.policies.refs()
    out = runner.invoke(app, [*args, "--resume"])
    assert out.exit_code == 0, out.output
    assert "resumed from the checkpoint at" in out.output
    assert trained.policies.get("killed").card["metrics"]["timesteps"] == 8192


@pytest.mark.slow
def test_a_sweep_runs_its_grid_as_tasks_and_prints_the_table(cluster, tmp_path):
    import irpo_data

    store = irpo_data.init_store(tmp_path / "store")
    args = ["sweep", "--task", "reach", "--seeds", "0", "--lambdas", "0.1", "--arms",
            "irpo,fixed", "--iterations", "1", "--goals", "keys:1000,1300,1600,1900",
            "--ppo-steps", "512", "--value-warmup", "256", "--bc-epochs", "2",
            "--select-every", "0", "--preset", "paper", "--name", "tiny", "--format", "json",
            "--store", str(store.root)]
    out = runner.invoke(app, args)
    assert out.exit_code == 0, out.output
    rows = json.loads(out.stdout)
    assert [(r["arm"], r["run"]) for r in rows] == [("irpo", "tiny-irpo-s0-l0.1"),
                                                   ("fixed", "tiny-fixed-s0-l0.1")]
    assert all(r["return"] is not None and r["ppo_env_steps"] == 512 for r in rows), rows
    assert store.policies.get("tiny-fixed-s0-l0.1").card["init"] == \
        store.policies.get("run-1-pi1_0").id  # the fixed arm starts from the cycle's π_1^0
    again = runner.invoke(app, args)  # found, not run again
    assert again.exit_code == 0, again.output
    assert json.loads(again.stdout) == rows
    assert len(list((store.root / "runs").glob("run-*.json"))) == 1


@pytest.mark.slow
def test_a_cycle_steps_its_ppo_envs_in_actors_on_the_cluster(cluster, tmp_path, monkeypatch):
    import irpo_data
    from irpo_train.envs import ray_envs

    made = []
    original = ray_envs.RayGroupVecEnv.__init__

    def counted(self, *args, **kwargs):
        original(self, *args, **kwargs)
        made.append(len(self.actors))

    monkeypatch.setattr(ray_envs.RayGroupVecEnv, "__init__", counted)
    store = irpo_data.init_store(tmp_path / "store")
    out = runner.invoke(app, ["cycle", "--task", "reach", "--iterations", "1", "--goals",
                              "keys:1000,1300,1600,1900", "--ppo-steps", "1024",
                              "--value-warmup", "256", "--bc-epochs", "2", "--preset", "paper",
                              "--envs", "2", "--env-processes", "2", "--select-every", "0",
                              "--executor", "ray", "--store", str(store.root)])
    assert out.exit_code == 0, out.output
    assert "run run-1 finished" in out.output
    assert made == [2]  # PPO's two env groups were two actors
