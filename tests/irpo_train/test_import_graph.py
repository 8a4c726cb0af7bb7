"""The shape of irpo_train, read from the imports of its source (every import counts: at module
level, in function bodies and under ``if TYPE_CHECKING``), with the helpers that hold
irpo_data's (:mod:`tests.irpo_data.test_import_graph`).

irpo_train is built in rooms, each on the ones below it::

    __init__.py             the front door: load_policy
    studies/                sweep: a grid of whole runs, their table
    report/                 report, report_page, export
    replay/                 registry (one entry per op), recorded, rebuild, reproduce, commands
    loop/                   train (the trainers on pinned versions), cycle (Algorithm 1)
    algos/                  bc, kl_ppo, selection, checkpoint
    rollouts/               rollout, scoring, evaluate, metrics
    envs/                   vec_env, env_groups, ray_cluster, ray_envs
    policy/                 policy_io, spaces, grouped_rollout (the NumPy forward pass)
    task/                   the Task; ppo_config, bc_config, cycle_config (no torch, no numpy)
    base/, tasks/           progress, shell, checks, settings; the tasks' environments

A module imports modules of its own room or of a room below, never one beside or above it (base/
and tasks/ share the bottom floor and import nothing of each other), and no two modules import
each other, even for types.
"""

import shutil
from pathlib import Path

import irpo_train
from tests.irpo_data.test_import_graph import cycles, import_graph, layer_problems

RANK = {"base": 0, "tasks": 0, "task": 1, "policy": 2, "envs": 3, "rollouts": 4, "algos": 5,
        "loop": 6, "replay": 7, "report": 8, "studies": 9, "": 10}
FRONT = ("irpo_train",)
ROOMS = sorted(r for r in RANK if r)


def _graph(package: Path) -> dict[str, set[str]]:
    return import_graph(package, "irpo_train")


def _copy(tmp_path: Path) -> Path:
    copy = tmp_path / "irpo_train"
    shutil.copytree(Path(irpo_train.__file__).parent, copy,
                    ignore=shutil.ignore_patterns("__pycache__"))
    return copy


def test_irpo_train_imports_only_rooms_below_and_has_no_cycle():
    graph = _graph(Path(irpo_train.__file__).parent)
    # the walk sees real imports, at module level and in function bodies
    assert "irpo_train.task.ppo_config" in graph["irpo_train.algos.kl_ppo"]
    assert "irpo_train.loop.train" in graph["irpo_train.replay.registry"]
    assert {m.split(".")[1] for m in graph if m not in FRONT} == set(ROOMS)
    assert layer_problems(graph, RANK, FRONT) == []
    assert cycles(graph) == []


def test_a_planted_upward_import_is_found(tmp_path):
    copy = _copy(tmp_path)
    config = copy / "task" / "ppo_config.py"
    config.write_text(config.read_text() + "\nif TYPE_CHECKING:\n"
                      "    from irpo_train.algos.kl_ppo import KLPPO\n")
    graph = _graph(copy)
    assert layer_problems(graph, RANK, FRONT) == [
        "irpo_train.task.ppo_config (task) imports irpo_train.algos.kl_ppo (algos), a room not "
        "below it"]
    assert any("irpo_train.task.ppo_config -> irpo_train.algos.kl_ppo" in c
               for c in cycles(graph))


def test_an_import_beside_its_room_is_found(tmp_path):
    copy = _copy(tmp_path)
    shell = copy / "base" / "shell.py"
    shell.write_text(shell.read_text() + "\n\ndef _quiet():\n"
                     "    from irpo_train.tasks.quiet import native_output_silenced\n\n"
                     "    return native_output_silenced\n")
    assert layer_problems(_graph(copy), RANK, FRONT) == [
        "irpo_train.base.shell (base) imports irpo_train.tasks.quiet (tasks), a room not below it"]


def test_a_module_beside_the_rooms_is_found(tmp_path):
    copy = _copy(tmp_path)
    (copy / "helpers.py").write_text("from irpo_train.task.task import Task\n")
    assert layer_problems(_graph(copy), RANK, FRONT) == [
        f"irpo_train.helpers lies in no room of {ROOMS}"]
