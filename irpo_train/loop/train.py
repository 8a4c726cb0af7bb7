"""Trainers on pinned versions, writing policies with a card that closes the lineage.

``train_bc_on``: version -> π_k^0 (Eq. 6). ``train_ppo_from``: π_k^0 -> π_k* (Eq. 7, KL to π_k^0).
``evaluate_policy``: deterministic rollouts of a stored policy over goals of the grid.
Each reads data only through ``Version.to_numpy`` and writes only through the policy registry.
"""

from __future__ import annotations

import contextlib
import dataclasses
import re
import shutil
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.logger import configure

from irpo_data.base import fsutil
from irpo_data.base.errors import InvalidData, PolicyNotFound
from irpo_data.core.policies import PolicyRecord, check_policy_files
from irpo_train.algos.bc import train_bc
from irpo_train.algos.checkpoint import Checkpointer, config_key
from irpo_train.algos.kl_ppo import make_kl_ppo
from irpo_train.algos.selection import BestCheckpoint
from irpo_train.base.checks import EXECUTORS
from irpo_train.base.progress import Reporter
from irpo_train.envs.ray_cluster import import_ray
from irpo_train.envs.vec_env import make_training_env, normalizer_state
from irpo_train.policy.policy_io import load_policy, read_policy_record, save_policy
from irpo_train.policy.spaces import check_trainable, check_trainable_columns, flatten_obs
from irpo_train.rollouts.metrics import summarise
from irpo_train.rollouts.rollout import ActorSpec, check_workers, rollout
from irpo_train.task.bc_config import UNTUNED_DEFAULTS
from irpo_train.task.ppo_config import SETTINGS_BEFORE
from irpo_train.task.task import GoalSet, Task, check_select_by, goals_spec


def bc_config(task: Task | str, **overrides: Any):
    """BC's settings on ``task``: the card's ``[bc]`` table (Table 7's values; ``use_sde`` there
    too), or on a card without one :data:`irpo_train.task.bc_config.UNTUNED_DEFAULTS`, with
    ``overrides`` (None values ignored) over either (:meth:`Task.bc_config`)."""
    task = Task.of(task)
    given = {k: v for k, v in overrides.items() if v is not None}
    return task.bc_config(**{**_bc_defaults(task), **given})


def _bc_defaults(task: Task) -> dict[str, Any]:
    """What the card's own ``[bc]`` reading leaves out: the untuned defaults where the card has
    no ``[bc]`` table (gSDE still where its ``[ppo]`` asks for it), and ``[bc] use_sde``, which
    :meth:`Task.bc_config` reads from ``[ppo]`` only."""
    table = task.raw.get("bc")
    if table is None:
        defaults = dict(UNTUNED_DEFAULTS)
        if "use_sde" in task.raw.get("ppo", {}):
            defaults.pop("use_sde")
        return defaults
    if "use_sde" in table:
        if not isinstance(table["use_sde"], bool):
            raise InvalidData(f"task card {task.name!r}, [bc]: use_sde must be true or false, "
                              f"not {table['use_sde']!r}")
        return {"use_sde": table["use_sde"]}
    return {}


def ppo_presets(task: Task | str) -> list[str]:
    """The PPO presets of the task card (:meth:`Task.ppo_presets`)."""
    return Task.of(task).ppo_presets()


def ppo_config(task: Task | str, preset: str | None = None, **overrides: Any):
    """The task card's PPO preset with ``overrides`` (:meth:`Task.ppo_config`)."""
    return Task.of(task).ppo_config(preset, **overrides)


def _next_bc_name(store) -> str:
    taken = store.policies.refs()
    n = 1
    while f"pi{n}_0" in taken:
        n += 1
    return f"pi{n}_0"


def _ppo_name(store, init: PolicyRecord) -> str:
    m = re.fullmatch(r"pi(\d+)_0", init.name or "")
    base = f"pi{m.group(1)}_star" if m else f"{init.name or 'pi'}_ppo"
    return store.policies.next_name(base)


def train_bc_on(
    store,
    dataset: str,
    task: Task | str | None = None,
    *,
    name: str | None = None,
    progress: Callable | None = None,
    reporter: Reporter | None = None,
    untrained: bool = False,
    **overrides: Any,
) -> PolicyRecord:
    """BC (Eq. 6) on a pinned version; the card names the version by id. ``progress`` hears
    each epoch's log; else ``reporter.epochs`` shows them. 0 epochs would commit the initial
    weights as if trained, and is refused unless ``untrained`` says that is the point (a start
    for PPO from scratch)."""
    version = store.get(dataset)
    _check_trainable_version(version, f"version {dataset}")
    task = Task.of_record(task, version.task, f"version {dataset} is of").check_code()
    config = bc_config(task, **overrides)
    if config.epochs == 0 and not untrained:
        raise InvalidData("--epochs 0 trains nothing: the policy would keep its initial "
                          "weights; give at least 1")
    store.check_writable()  # refused before training, not at the commit after it
    if name is not None:
        store.policies.refs_table.check_new(name)
    if progress is None and reporter is not None:
        with reporter.epochs("BC", config.epochs) as bar:
            record = _train_bc(store, version, task, config, name, bar)
    else:
        record = _train_bc(store, version, task, config, name, progress)
    note = record.card["metrics"].get("kept")
    if note and reporter is not None:
        reporter.notice(note)
    return record


def _check_trainable_version(version, what: str) -> None:
    """Refuse a version BC cannot train on, by its columns and, where it came from Minari, by
    the spaces it was imported with (a MultiDiscrete is stored as integers, as a Box of them)."""
    from irpo_data.interop.minari import minari_source

    check_trainable_columns(version.spec, what)
    found = minari_source(version)
    if found and "observation_space" in found[1] and "action_space" in found[1]:
        from minari.serialization import deserialize_space

        check_trainable(deserialize_space(found[1]["observation_space"]),
                        deserialize_space(found[1]["action_space"]), what)


def _train_bc(store, version, task: Task, config, name: str | None, progress) -> PolicyRecord:
    obs_space, act_space, _ = task.spaces()
    arrays = version.to_numpy(["obs", "action"])
    obs_keys = [k for k in arrays if k.startswith("obs")]
    if obs_keys == ["obs"]:
        obs = arrays["obs"].astype(np.float32, copy=False)
    else:
        obs = flatten_obs({k[4:]: arrays[k] for k in obs_keys})
    policy, result = train_bc(obs, arrays["action"], obs_space, act_space, config, progress)
    card = {
        "algo": "bc", "task": task.name, "dataset": version.id, "init": None, "reference": None,
        "hyperparameters": dataclasses.asdict(config), "seed": config.seed,
        "metrics": {"best_epoch": result.best_epoch, "best_val_nll": result.best_val_nll,
                    "epochs_run": result.epochs_run, "stopped_early": result.stopped_early,
                    "kept": result.kept_note(),
                    "n_train": result.n_train, "n_val": result.n_val},
        "curve": [dataclasses.asdict(e) for e in result.history],
    }
    with store.writing():
        staged = store.policies.staging()
        save_policy(policy, staged, meta={"task": task.name, "dataset": version.id})
        return store.policies.commit(staged, card, name or _next_bc_name(store))


def ppo_checkpoint_dir(store, init_id: str, task: Task | str, config, select_every: int,
                       select_goals: str | GoalSet, train_goals: str | GoalSet | None = None,
                       select_by: str | None = None, value_from: str | None = None):
    """Where a PPO run's checkpoint lives: one folder per (π^0, task, settings, the policy V(s)
    starts from); ``select_by`` None: the task card's rank."""
    task = Task.of(task)
    settings = {k: v for k, v in dataclasses.asdict(config).items()
                if k not in ("device", "verbose", "num_threads", "update_threads",
                              "checkpoint_every")
                and not (k in SETTINGS_BEFORE and v == SETTINGS_BEFORE[k])}
    keyed = {"init": init_id, "task": task.name, "config": settings,
             "select_every": select_every, "select_goals": goals_spec(select_goals),
             "train_goals": goals_spec(train_goals)}
    rank = select_by or task.selection_rank
    if select_every and rank != "return":
        keyed["select_by"] = rank
    if value_from is not None:
        keyed["value_from"] = value_from
    return store.root / "checkpoints" / f"ppo-{config_key(keyed)}"


def train_ppo_from(
    store,
    init: str,
    task: Task | str | None = None,
    *,
    name: str | None = None,
    callback=None,
    select_every: int = 0,
    select_goals: str | GoalSet | None = "sample:128",
    select_workers: int = 1,
    select_seed: int | None = None,
    select_by: str | None = None,
    on_selection: Callable[[Any], None] | None = None,
    preset: str | None = None,
    train_goals: str | GoalSet | None = None,
    checkpoint_dir=None,
    resume: bool = False,
    notify: Callable[[str], None] | None = None,
    log: str | None = None,
    executor: str = "local",
    value_from: str | None = None,
    **overrides: Any,
) -> PolicyRecord:
    """KL-regularised PPO (Eq. 7) from a stored policy, KL to that policy frozen.

    The settings are the task card's ``preset`` with ``overrides`` (:func:`ppo_config`).
    ``train_goals`` (``sample:N``, ``grid``, ``keys:…``, or a goal set the caller resolved):
    training episodes draw their goals from those cells' centres; None: from the env's own goal
    distribution.
    ``select_every`` > 0 keeps the best checkpoint, scored every that many env steps on
    ``select_goals`` (:class:`irpo_train.algos.selection.BestCheckpoint`; None:
    :func:`default_select_goals`), ranked by ``select_by``
    (``return`` or ``success``; None: the task card's ``[ppo] select_by``), its episodes seeded
    by ``select_seed`` (None: the run's seed) and run in ``select_workers`` processes; 0 keeps
    the last. ``on_selection`` is handed the selection at the end (its ``start_metrics``, an
    evaluation of ``init`` when the warm-up left its actor unchanged, and ``best_rollout()``,
    the kept weights' episodes).
    With ``checkpoint_every`` > 0 the run saves its state in ``checkpoint_dir`` (default: a
    folder under ``<store>/checkpoints/`` named by the run's inputs); ``resume`` continues from
    it, else a checkpoint left there is discarded. The checkpoint is removed once the policy is
    committed. ``log`` (``csv``, ``json``, ``tensorboard``, or several, comma-separated): SB3's
    training log, written into the policy's folder (``progress.csv``, …). ``executor``:
    where the env groups step, ``local`` processes or ``ray`` actors (the same numbers;
    :mod:`irpo_train.envs.ray_envs`). ``value_from``: a stored policy of the same task and
    architecture whose V(s) PPO starts from (the previous iteration's π*, so that an iteration
    continues the critic the last one learned instead of restarting it); None: V(s) as the
    preset's ``value_init`` says. The card records it, so the run replays."""
    notify = notify or (lambda message: None)
    record = store.policies.get(init)
    task = Task.of_record(task, record.task, f"policy {init} was trained for").check_code()
    check_trainable(*task.spaces()[:2], f"task {task.name!r}")
    config = _ppo_settings(task, preset, record, overrides, notify)  # refused before any work
    check_executor(executor)
    log_formats = log_formats_of(log)
    store.check_writable()
    if name is not None:
        store.policies.refs_table.check_new(name)
    check_select_by(select_by, select_every)
    select_goals = select_goals or default_select_goals(task)
    init_policy = load_policy(record.folder, device=config.device)
    value_from, value_policy = _value_policy(store, value_from, task, config.device)
    selector = None
    if select_every:
        seed = (config.seed or 0) if select_seed is None else select_seed
        selector = BestCheckpoint(task, select_every, select_goals, seed=seed,
                                  workers=select_workers, rank=select_by)
    goals = task.goal_centres(train_goals, config.seed or 0)
    env = make_training_env(task, config.n_envs, config.env_processes,
                            normalize_reward=config.normalize_reward, gamma=config.gamma,
                            goals=goals, max_episode_steps=config.train_max_episode_steps,
                            failure_penalty=config.failure_penalty, executor=executor)
    log_dir = _training_log(log_formats)
    try:
        model = make_kl_ppo(env, init_policy, config, value_policy=value_policy)
        if log_dir is not None:
            model.set_logger(configure(str(log_dir), log_formats))
        learn_steps = model.learn_timesteps(config.total_timesteps)  # refuses a warm-up-only run
        checkpointer = None
        if config.checkpoint_every:
            folder = checkpoint_dir or ppo_checkpoint_dir(store, record.id, task, config,
                                                          select_every, select_goals,
                                                          train_goals, select_by, value_from)
            extras = {"selection": selector} if selector else {}
            checkpointer = Checkpointer(folder, config.checkpoint_every, extras)
            model.after_update = checkpointer
            if resume and checkpointer.resume(model, learn_steps):
                notify(f"resumed from the checkpoint at {model.num_timesteps:,} env steps")
            elif resume:
                raise InvalidData("no checkpoint of this PPO run to resume (same --init, task "
                                  "and settings)")
            else:
                checkpointer.discard()
        callbacks = [cb for cb in (callback, selector) if cb is not None]
        model.learn(learn_steps - model.num_timesteps, callback=callbacks or None,
                    reset_num_timesteps=model.num_timesteps == 0)
        normalizer = normalizer_state(model.env)
    finally:
        env.close()
        if selector is not None:
            selector.close()
    if selector is not None and on_selection is not None:
        on_selection(selector)
    if selector is not None and selector.history:
        where = (f"the {len(selector.keys)} selection goals" if task.grid is not None else
                 f"{len(selector.keys)} selection episodes of its one goal")
        if selector.kept_start():
            notify(f"no checkpoint scored above π^0 ({record.name or record.id[:12]}) on "
                   f"{where}: the policy keeps π^0's actor")
        else:  # what selection ranked, as the command's one line of what PPO gained
            kept = next(p for p in selector.history if p["timesteps"] == selector.best_timesteps)
            notify(f"π^0 → π* on {where}: {_scores(selector.history[0], kept)} (the "
                   f"checkpoint at {kept['timesteps']:,} env steps)")
    card = {
        "algo": "kl_ppo", "task": task.name, "dataset": record.card.get("dataset"),
        "init": record.id, "reference": record.id, "preset": config.preset,
        "train_goals": goals_spec(train_goals),
        "hyperparameters": dataclasses.asdict(config), "seed": config.seed,
        "lambda": {"value": config.kl_coef, "reduction": config.kl_reduction,
                   "meaning": _lambda_meaning(config.kl_reduction)},
        "metrics": {"timesteps": int(model.num_timesteps),
                    "warmup_timesteps": model.warmup_timesteps(),
                    "log_std_shift": model.log_std_shift,
                    "reward_normalization": normalizer},
        "curve": list(model.kl_history),
        "selection": selector.card() if selector else None,
    }
    if value_from is not None:  # absent on a card whose V(s) started as value_init says
        card["value_from"] = value_from
    if log_formats:  # what rebuilding it needs (the log's files are in the policy's folder)
        card["log"] = log_formats
    with store.writing():
        staged = store.policies.staging()
        save_policy(model.policy, staged, meta={"task": task.name, "init": record.id,
                                                "reward_normalization": normalizer})
        _keep_training_log(log_dir, staged)
        committed = store.policies.commit(staged, card, name or _ppo_name(store, record))
    if checkpointer is not None:
        checkpointer.discard()
    return committed


SELECT_GOALS = 32
"""The cells ``train ppo`` scores its checkpoints on by default: twice the authors' 16."""


def default_select_goals(task: Task) -> str:
    """``sample:32`` (:data:`SELECT_GOALS`), or every cell of a grid that has no more."""
    if task.grid is not None and task.grid.size <= SELECT_GOALS:
        return "grid"
    return f"sample:{SELECT_GOALS}"


def _value_policy(store, value_from: str | None, task: Task, device: str):
    """(its whole id, the policy) whose V(s) PPO starts from ((None, None): none), refused in
    one line when it is of another task."""
    if value_from is None:
        return None, None
    source = store.policies.get(value_from)
    if source.task != task.name:
        raise InvalidData(f"--value-from {value_from}: a policy of task {source.task!r}, not "
                          f"{task.name!r}")
    return source.id, load_policy(source.folder, device=device)


def _ppo_settings(task: Task, preset: str | None, init: PolicyRecord,
                  overrides: dict[str, Any], notify: Callable[[str], None]):
    """The card's preset with ``overrides``; gSDE or not as π^0 was trained unless ``use_sde``
    is given (PPO fine-tunes π^0's own weights, so the two must agree: a BC policy without gSDE,
    the default on a card without ``[bc]``, gets PPO without it)."""
    if overrides.get("use_sde") is not None:
        return task.ppo_config(preset, **overrides)  # a mismatch is refused, saying why
    init_sde = bool(read_policy_record(init.folder)["spec"].get("use_sde"))
    config = task.ppo_config(preset, **{**overrides, "use_sde": init_sde})
    if init_sde != task.ppo_config(preset).use_sde:
        preset_words = f"preset {config.preset!r}" if config.preset else "default settings"
        notify(f"PPO {'with' if init_sde else 'without'} gSDE, as π^0 "
               f"({init.name or init.id[:12]}) was trained, where the {preset_words} would "
               f"{'not ' if init_sde else ''}use it")
    return config


def check_executor(executor: str) -> None:
    """Refuse an executor that is neither ``local`` nor ``ray``, and ``ray`` without Ray."""
    if executor not in EXECUTORS:
        raise InvalidData(f"unknown executor {executor!r}; use {' or '.join(EXECUTORS)}")
    if executor == "ray":
        import_ray()


LOG_FORMATS = ("csv", "json", "tensorboard")


def log_formats_of(log: str | None) -> list[str]:
    """``--log csv,json`` as SB3's logger formats; an unknown one, or tensorboard without its
    package, is refused before any work."""
    if log is None:
        return []
    formats = [f.strip() for f in str(log).split(",") if f.strip()]
    bad = [f for f in formats if f not in LOG_FORMATS]
    if bad or not formats:
        raise InvalidData(f"--log takes {', '.join(LOG_FORMATS)} (or several, comma-separated), "
                          f"not {log!r}")
    if "tensorboard" in formats:
        try:
            import tensorboard  # noqa: F401
        except ImportError:
            raise InvalidData("--log tensorboard needs the tensorboard package: pip install "
                              "tensorboard") from None
    return formats


def _training_log(formats: list[str]):
    return Path(tempfile.mkdtemp(prefix="irpo-ppo-log-")) if formats else None


def _keep_training_log(log_dir, staged) -> None:
    """The log's files into the policy's folder (checksummed in its card like the weights)."""
    if log_dir is None:
        return
    for path in sorted(log_dir.rglob("*")):
        if path.is_file():
            shutil.copyfile(path, staged / path.name)
    shutil.rmtree(log_dir, ignore_errors=True)


def _scores(start: dict[str, Any], kept: dict[str, Any]) -> str:
    """``success 0.59 → 0.66, return -44.66 → -40.12``: two selection points side by side
    (the success rate only where the task defines one)."""
    parts = [] if start.get("success_rate") is None else [
        f"success {start['success_rate']:.3f} → {kept['success_rate']:.3f}"]
    return ", ".join([*parts, f"return {start['return_mean']:.2f} → {kept['return_mean']:.2f}"])


def _lambda_meaning(reduction: str) -> str:
    if reduction == "mean":
        return "λ weighs KL(π_ref ‖ π) per action dimension, averaged over dimensions and states"
    return "λ weighs KL(π_ref ‖ π) of the joint action distribution, averaged over states"


def evaluate_policy(
    store, policy: str, task: Task | str | None = None, goals: str | GoalSet | None = None, *,
    seed: int = 0,
    workers: int = 1, progress: Callable | None = None, run: str | None = None,
    step: str | None = None, reporter: Reporter | None = None,
) -> dict[str, Any]:
    """Success rate, return and length (mean ± std) of deterministic rollouts over goals (None:
    :func:`default_eval_goals`), kept in the store as an evaluation record (``evals`` in sql;
    ``run``/``step`` say where from).
    ``progress`` hears each goal's stats; else ``reporter.rollout`` shows them."""
    record = store.policies.get(policy)
    task = Task.of_record(task, record.task, f"policy {policy} was trained for").check_code()
    goals = goals or _default_eval_goals(task, reporter)
    metrics = _deterministic_metrics(task, record.folder, record.id, goals, seed, workers,
                                     reporter, progress, store)
    try:
        store.record_eval(policy=record.id, task=task.name, goals=goals_spec(goals), seed=seed,
                          metrics=metrics, run=run, step=step)
    except OSError as e:  # a read-only store: the metrics are still the caller's
        if reporter is not None:
            reporter.notice(f"warning: the evaluation was not kept in the store "
                            f"({e.strerror or e})")
        elif run is not None:  # a cycle cannot go on without its records
            raise
    return metrics | {"policy": record.id, "task": task.name, "goals": goals_spec(goals)}


def evaluate_policy_folder(folder, goals: str | None = None, *, task: Task | str | None = None,
                           seed: int = 0, workers: int = 1,
                           reporter: Reporter | None = None) -> dict[str, Any]:
    """:func:`evaluate_policy` of a policy folder outside any store (a stored policy's folder
    copied out: ``weights.pt``, ``policy.json``, ``card.json``), every file checked against its
    card first. Nothing is recorded."""

    folder = Path(folder)
    if not folder.is_dir():
        raise PolicyNotFound(f"no policy folder {folder}")
    check_policy_files(folder)  # the card is a regular file, its files the ones it pins
    card = fsutil.parse_json((folder / "card.json").read_bytes())
    task = Task.of_record(task, card.get("task"), f"policy {folder} was trained for")
    task.check_code()
    goals = goals or _default_eval_goals(task, reporter)
    metrics = _deterministic_metrics(task, folder, card["id"], goals, seed, workers, reporter)
    return metrics | {"policy": card["id"], "task": task.name, "goals": goals}


EVAL_GOALS = 256
"""The most cells an evaluation told no goals runs: a grid of more (Reach's 4,096) is sampled."""


def default_eval_goals(task: Task | str) -> str:
    """What ``eval`` runs when told no goals: every cell of a grid of at most
    :data:`EVAL_GOALS` cells, a seeded ``sample:256`` of a larger one, and on a task of one
    cell :data:`~irpo_train.task.task.SINGLE_GOAL_EPISODES` episodes of its goal."""
    task = Task.of(task)
    if task.grid is None or task.grid.size <= EVAL_GOALS:
        return task.default_goals
    return f"sample:{EVAL_GOALS}"


def _default_eval_goals(task: Task, reporter: Reporter | None) -> str:
    goals = default_eval_goals(task)
    if reporter is not None and task.grid is not None and goals != "grid":
        reporter.notice(f"eval on {goals} of the grid's {task.grid.size:,} cells (the default; "
                        "--goals grid runs them all)")
    return goals


def _deterministic_metrics(task: Task, folder, policy_id: str, goals: str | GoalSet, seed: int,
                           workers: int, reporter: Reporter | None,
                           progress: Callable | None = None, store=None) -> dict[str, Any]:
    """:func:`irpo_train.rollouts.metrics.summarise` of the policy in ``folder`` on ``goals``, one
    deterministic episode per goal (the one body of both evaluations above)."""
    keys = task.goal_keys(goals, seed, store)
    check_workers(workers)
    spec = ActorSpec("policy", str(folder), f"policy:{policy_id}")
    with _progress(reporter, progress, "eval", len(keys), task) as bar:
        result = rollout(task, spec, keys, seed=seed, keep="all", workers=workers, progress=bar)
    return summarise(result.episodes, result.stats.tried)


def record_demos(store, task: Task | str, demonstrator: str = "pid", goals: str | None = None, *,
                 reporter: Reporter | None = None, **options: Any):
    """Run the task's imperfect demonstrator over ``goals`` -> a new version (D_E), or None when
    no episode is kept. ``options``: :func:`irpo_train.rollouts.rollout.record_evaluated`'s (seed,
    keep, workers, name, executor). Returns ``(version or None, stats)``."""
    from irpo_train.rollouts.rollout import ActorSpec, record

    task = Task.of(task).check_code(demonstrator=demonstrator)
    goals = goals or task.default_goals
    total = len(task.goal_keys(goals, options.get("seed", 0), store))
    _check_before_work(store, options)
    spec = ActorSpec("demonstrator", demonstrator, f"demonstrator:{demonstrator}")
    with _progress(reporter, None, "demos", total, task) as bar:
        return record(store, task, spec, goals, op="demos", progress=bar, **options)


def record_rollout(store, policy: str, task: Task | str | None = None, goals: str | None = None,
                   *,
                   reporter: Reporter | None = None, **options: Any):
    """Roll out a stored policy over ``goals`` -> a new version (D'_k) with lineage to the
    policy. Returns ``(version or None, stats)``."""
    from irpo_train.rollouts.rollout import ActorSpec, record

    rec = store.policies.get(policy)
    task = Task.of_record(task, rec.task, f"policy {rec.name} was trained for").check_code()
    goals = goals or task.default_goals
    total = len(task.goal_keys(goals, options.get("seed", 0), store))
    _check_before_work(store, options)
    spec = ActorSpec("policy", str(rec.folder), f"policy:{rec.id}")
    with _progress(reporter, None, "rollout", total, task) as bar:
        return record(store, task, spec, goals, parents=[rec.id], progress=bar, **options)


def record_play(store, task: Task | str, episodes: int, seconds: float, *,
                reporter: Reporter | None = None, **options: Any):
    """Free flights of the task's play actor -> a new version, for ``relabel``. ``options``:
    :func:`irpo_train.rollouts.rollout.record_play`'s (seed, workers, name). Returns ``(version or
    None, stats)``."""
    from irpo_train.rollouts.rollout import record_play as record

    task = Task.of(task).check_code(play=True)
    bars = contextlib.nullcontext(None) if reporter is None else reporter.play("play", episodes)
    with bars as bar:
        return record(store, task, episodes, seconds, progress=bar, **options)


def _check_before_work(store, options: dict[str, Any]) -> None:
    """A recording's name and worker count, refused before its progress bar and its episodes."""
    store.check_writable()
    store.check_new_name(options.get("name"))
    check_workers(options.get("workers", 1))


def _progress(reporter: Reporter | None, progress: Callable | None, label: str, total: int,
              task: Task | None = None):
    """``progress`` as it is, else the reporter's bar of ``total`` goals (of ``task``), else
    nothing."""
    if progress is not None or reporter is None:
        return contextlib.nullcontext(progress)
    return reporter.rollout(label, total, task)
