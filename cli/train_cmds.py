"""Commands that run environments or trainers: demos, rollout, train, eval, policies.

``irpo_train`` (and so torch) is imported inside each command, never at start-up.
"""

from __future__ import annotations

import shlex
import sys
from contextlib import contextmanager
from pathlib import Path
from typing import Annotated, NoReturn

import typer

from irpo_cli.options import (
    CYCLE,
    PPO,
    CardOpt,
    StoreOpt,
    TrustOpt,
    comma_list,
    default,
    option,
    ppo_option,
    preset_note,
)
from irpo_cli.options import open_named as _open
from irpo_cli.output import (
    CreatedFormatOpt,
    Format,
    FormatOpt,
    OutOpt,
    bar,
    console,
    count,
    emit_record,
    emit_rows,
    err_console,
    lazy_bar,
    notice,
    open_bar,
    policy_record,
    print_created,
    short,
    version_record,
)

NameOpt = Annotated[str | None, typer.Option("--name", help="Name of what this writes.")]
GOALS_HELP = ("grid, sample:N, keys:a,b,…, uncovered:VERSION (the cells VERSION has no demo "
              "for) or worst:N:VERSION (its N covered cells of lowest f).")
GoalsOpt = Annotated[str | None, typer.Option(
    "--goals", help=GOALS_HELP + " (default: grid; a task of one cell: sample:10, ten "
    "episodes of its goal)", show_default=False)]
WorkersOpt = Annotated[int, typer.Option("--workers", help="Environment processes.")]
SEED_MAX = 2**31 - 1  # episode k is seeded seed + k; every seed a 32-bit one
SeedOpt = Annotated[int, typer.Option("--seed", min=0, max=SEED_MAX,
                                      help="Seeds goal sampling and each episode.")]
TrainSeedOpt = Annotated[int, typer.Option(
    "--seed", min=0, max=SEED_MAX,
    help="Seeds the trainer (network initialisation, shuffling, PPO's episodes).")]
CycleSeedOpt = Annotated[int, typer.Option(
    "--seed", min=0, max=SEED_MAX,
    help="Seeds goal sampling, episodes and the trainers (iteration k: seed + k).")]
PolicyTaskOpt = Annotated[str | None, typer.Option(
    "--task", help="Task (default: the policy's or dataset's).", show_default=False)]
KeepOpt = Annotated[str, typer.Option("--keep", help="successful (as the paper's D_E) or all.")]
ExecutorOpt = Annotated[str, typer.Option("--executor", help="local (processes) or ray.")]
PPOExecutorOpt = Annotated[str, typer.Option(
    "--executor", help="Where the env groups step: local (processes) or ray (one actor per "
    "--env-processes group; a local Ray, or the cluster RAY_ADDRESS names).")]


@contextmanager
def rollout_progress(total: int, label: str = "rollout", task=None):
    """A bar of goals done on stderr, with successes so far and steps/s; of episodes where
    ``task`` has one cell, and without successes where it defines none (its return is what
    counts, and the result says it)."""
    from irpo_data.task.rules import defines_success

    card = None if task is None else task.card
    unit = "episodes" if card is not None and card.grid is None else "goals"
    successes = card is None or defines_success(card)
    with bar(label, total, unit) as b:

        def update(stats) -> None:
            rate = f"{stats.steps_per_second:,.0f} steps/s"
            b.update(stats.tried, f"succeeded {stats.succeeded}, {rate}" if successes else rate)

        yield update


@contextmanager
def play_progress(total: int, label: str = "play"):
    """A bar of flights done on stderr, with steps/s."""
    with lazy_bar(label, total, "flights") as b:
        yield lambda stats: b.update(stats.tried, f"{stats.steps_per_second:,.0f} steps/s")


def _report(version, stats, play: bool = False, fmt: str = "table") -> None:
    """What a rollout (or, with ``play``, a play recording) tried and wrote: a line, or (``fmt``
    json) the version's record with the rollout's counts."""
    head = (f"flew {count(stats.tried, 'flight')}, {stats.steps} steps" if play
            else f"tried {stats.tried} goals, {stats.succeeded} succeeded")
    notice(head + (f", {stats.diverged} diverged (dropped)" if stats.diverged else "")
           + f"; {stats.steps_per_second:,.0f} steps/s")
    unit = "flight" if play else "episode"
    if fmt == "json":
        counts = {"tried": stats.tried, "succeeded": stats.succeeded,
                  "diverged": stats.diverged, "env_steps": stats.steps}
        emit_record(version_record(version, **counts) if version is not None else
                    {"kind": "version", "id": None, "written": False, **counts}, "json")
    elif version is None:
        console.print(f"no {unit} kept: nothing written")
    else:
        print_created(version, unit)


def demos(
    task: Annotated[str, typer.Option("--task", help="reach or attitude, or a task of a "
                                       "--card or of the store's cards.")],
    card: CardOpt = None,
    trust: TrustOpt = False,
    demonstrator: Annotated[str, typer.Option(
        "--demonstrator", help="The task's demonstrator (reach, attitude: pid).")] = "pid",
    goals: GoalsOpt = None, keep: KeepOpt = "successful", workers: WorkersOpt = 1,
    seed: SeedOpt = 0, executor: ExecutorOpt = "local", name: NameOpt = None,
    fmt: CreatedFormatOpt = "table", store: StoreOpt = None,
) -> None:
    """Run the task's imperfect demonstrator over goals of the grid -> a new version (D_E)."""
    from irpo_train.loop.train import record_demos

    version, stats = record_demos(_open(store), task, demonstrator, goals, reporter=_Bars(),
                                  seed=seed, keep=keep, workers=workers, name=name,
                                  executor=executor)
    _report(version, stats, fmt=fmt)


def rollout(
    policy: Annotated[str | None, typer.Option(
        "--policy", help="A stored policy: name, id or prefix (with --actor policy).",
        show_default=False)] = None,
    actor: Annotated[str, typer.Option(
        "--actor", help="policy (a stored policy over goals) or play (the task's free flight, "
        "aimed at no goal: a stand-in for human play data, for `relabel`).")] = "policy",
    card: CardOpt = None,
    trust: TrustOpt = False,
    task: PolicyTaskOpt = None,
    goals: Annotated[str | None, typer.Option(
        "--goals", help="With --actor policy: " + GOALS_HELP + " (default: grid)",
        show_default=False)] = None,
    keep: Annotated[str | None, typer.Option(
        "--keep", help="With --actor policy: successful (as the paper's D_E) or all "
        "(default: successful).", show_default=False)] = None,
    episodes: Annotated[int | None, typer.Option(
        "--episodes", help="With --actor play: the number of flights.", show_default=False)] = None,
    seconds: Annotated[float | None, typer.Option(
        "--seconds", help="With --actor play: each flight's length in simulated seconds "
        "(shorter where it crashes).", show_default=False)] = None,
    workers: WorkersOpt = 1,
    seed: SeedOpt = 0, executor: ExecutorOpt = "local", name: NameOpt = None,
    fmt: CreatedFormatOpt = "table", store: StoreOpt = None,
) -> None:
    """Roll out a stored policy over goals -> a new version (D'_k), lineage to the policy; or,
    with --actor play, record free flights of the task's play actor (relabel turns them into
    demonstrations)."""
    from irpo_data.base.errors import InvalidData
    from irpo_train.loop.train import record_play, record_rollout

    if actor == "play":
        extra = [f for f, v in (("--policy", policy), ("--goals", goals), ("--keep", keep))
                 if v is not None] + (["--executor"] if executor != "local" else [])
        if extra:
            raise InvalidData(f"{', '.join(extra)} {'does' if len(extra) == 1 else 'do'} not "
                              "apply to --actor play")
        if task is None or episodes is None or seconds is None:
            raise InvalidData("--actor play needs --task, --episodes and --seconds")
        version, stats = record_play(_open(store), task, episodes, seconds, reporter=_Bars(),
                                     seed=seed, workers=workers, name=name)
        _report(version, stats, play=True, fmt=fmt)
        return
    if actor != "policy":
        raise InvalidData(f"--actor must be policy or play, not {actor!r}")
    if policy is None or episodes is not None or seconds is not None:
        raise InvalidData("--actor policy needs --policy, and takes no --episodes or --seconds")
    version, stats = record_rollout(_open(store), policy, task, goals,
                                    reporter=_Bars(), seed=seed, keep=keep or "successful",
                                    workers=workers, name=name, executor=executor)
    _report(version, stats, fmt=fmt)


train_app = typer.Typer(help="Train policies on pinned versions.", no_args_is_help=True)


BC_DEFAULTS = "(default: the task card's bc table, else, as on a card derived from a dataset,"


@train_app.command("bc")
def train_bc(
    dataset: Annotated[str, typer.Option("--dataset", help="Version to clone.")],
    card: CardOpt = None,
    trust: TrustOpt = False,
    task: PolicyTaskOpt = None,
    epochs: Annotated[int | None, typer.Option(
        "--epochs", min=0, help=f"Passes over the demos. {BC_DEFAULTS} 100)",
        show_default=False)] = None,
    patience: Annotated[int | None, typer.Option(
        "--patience", min=0, help="Early stopping: end the run once the validation NLL has not "
        "fallen for N epochs (the policy is the best epoch's either way); 0 runs every epoch. "
        f"{BC_DEFAULTS} 10)", show_default=False)] = None,
    sde: Annotated[bool | None, typer.Option(
        "--sde/--no-sde", help="The policy's Gaussian: gSDE (σ a function of the state, as "
        "the paper's PPO explores) or a plain one; PPO from this policy uses the same. "
        "(default: the task card's, on the built-in tasks --sde; on a card without a bc "
        "table, as one derived from a dataset, --no-sde)", show_default=False)] = None,
    lr: Annotated[float | None, typer.Option(
        "--lr", help="Adam's learning rate. (default: the card's, else "
        "1e-3)", show_default=False)] = None,
    batch_size: Annotated[int | None, typer.Option(
        "--batch-size", min=1, help="State-action pairs per gradient step. (default: the "
        "card's, else 256)", show_default=False)] = None,
    seed: TrainSeedOpt = 0, name: NameOpt = None, fmt: CreatedFormatOpt = "table",
    store: StoreOpt = None,
) -> None:
    """Behaviour cloning (Eq. 6) with the task card's Table 7 values -> a policy (pi1_0, …).
    Says on stderr when the epoch it keeps (lowest validation NLL) is far below --epochs."""
    from irpo_train.loop.train import train_bc_on

    rec = train_bc_on(_open(store), dataset, task, name=name, reporter=_Bars(), epochs=epochs,
                      patience=patience, use_sde=sde, lr=lr, batch_size=batch_size, seed=seed)
    if fmt == "json":
        emit_record(policy_record(rec), "json")
        return
    m = rec.card["metrics"]
    console.print(f"{rec.name} {rec.id}  (BC on {short(rec.card['dataset'])}, epoch "
                  f"{m['best_epoch']} of {m['epochs_run']} run)")


FloorOpt = Annotated[float | None, typer.Option(
    "--log-std-floor", help="Raise the median of π's log σ parameters to at least this before "
    "PPO (BC on a deterministic policy's rollouts leaves σ too small to explore); π_ref keeps "
    "BC's σ. Default: BC's σ, as the paper.")]
SelectOpt = Annotated[int, typer.Option(
    "--select-every", help="Keep PPO's best checkpoint, scored every N env steps on "
    "--select-goals (the authors' EvalCallback), π^0 the first candidate, so the policy is "
    "never worse than π^0 there; 0 keeps the last.")]
SelectByOpt = Annotated[str | None, typer.Option(
    "--select-by", help="What checkpoint selection ranks by: return (success rate on ties) or "
    "success (mean return on ties). (default: the task card's; attitude: success, as the "
    "authors' callback; the other tasks: return)", show_default=False)]
PresetOpt = Annotated[str | None, typer.Option(
    "--preset", help="The task card's PPO preset: paper (Table 8: 1 env, minibatch 64, warm-up "
    "inside the budget) or authors (their code: 8 envs, minibatch 256, reward normalisation, "
    "a separate 1M-step warm-up, 10M steps) or tuned (reach: the authors' with λ 0.03, a 50k "
    "warm-up and 300k steps; attitude: Table 8 with minibatch 256, normalised rewards, λ 0.03, "
    "a 100k warm-up in 400k steps, and a crash charged -1 per step left). (default: the card's; "
    "reach: tuned, attitude: paper)",
    show_default=False)]
LambdaOpt = Annotated[float | None, ppo_option(
    "kl_coef", "--lambda", note="λ ≥ 0; with --kl-reduction mean it weighs nats per action "
    "dimension (the authors' unit).")]
ReductionOpt = Annotated[str | None, ppo_option("kl_reduction", "--kl-reduction")]
EnvsOpt = Annotated[int | None, ppo_option("n_envs", "--envs")]
ProcsOpt = Annotated[int | None, ppo_option("env_processes", "--env-processes")]
WarmupOpt = Annotated[int | None, ppo_option("value_warmup_steps", "--value-warmup")]
LrOpt = Annotated[float | None, ppo_option("learning_rate", "--lr", "--ppo-lr")]
CkptOpt = Annotated[int | None, ppo_option("checkpoint_every", "--checkpoint-every")]


@train_app.command("ppo")
def train_ppo(
    init: Annotated[str, typer.Option("--init", help="The BC policy to start from (π_ref): "
                                      "name, id or prefix.")],
    card: CardOpt = None,
    trust: TrustOpt = False,
    task: Annotated[str | None, typer.Option("--task", help="Task (default: the policy's).",
                                             show_default=False)] = None,
    preset: PresetOpt = None, lam: LambdaOpt = None, kl_reduction: ReductionOpt = None,
    steps: Annotated[int | None, ppo_option("total_timesteps", "--steps", "--ppo-steps")] = None,
    warmup: WarmupOpt = None, lr: LrOpt = None, envs: EnvsOpt = None,
    env_processes: ProcsOpt = None,
    kl_schedule: Annotated[str, option(PPO, "kl_schedule", "--kl-schedule")
                           ] = default(PPO, "kl_schedule"),
    train_goals: Annotated[str | None, typer.Option(
        "--train-goals", help="Cells whose centres PPO's training episodes take as goals "
        "(grid, sample:N or keys:…). (default: the env's own goal distribution)",
        show_default=False)] = None,
    select_every: SelectOpt = 8192,
    select_by: SelectByOpt = None,
    select_goals: Annotated[str | None, typer.Option(
        "--select-goals", help="Goals that score the checkpoints (grid, sample:N or keys:…). "
        "(default: --train-goals, else sample:32, twice the authors' 16)",
        show_default=False)] = None,
    log_std_floor: FloorOpt = None,
    workers: Annotated[int, typer.Option(
        "--workers", help="Processes that run the checkpoint scores' episodes (the scores "
        "do not depend on it).")] = 1,
    checkpoint_every: CkptOpt = None,
    resume: Annotated[bool, typer.Option(
        "--resume", help="Continue this run (same --init and settings) from its last "
        "checkpoint.")] = False,
    log: Annotated[str | None, typer.Option(
        "--log", help="Write Stable-Baselines3's training log into the policy's folder: csv, "
        "json or tensorboard (tensorboard needs the tensorboard package), or several: csv,json.",
        show_default=False)] = None,
    executor: PPOExecutorOpt = "local",
    value_from: Annotated[str | None, typer.Option(
        "--value-from", help="A policy of the same task and architecture (name, id or prefix) "
        "whose V(s) PPO starts from, such as the previous iteration's π*, instead of a fresh "
        "critic; the actor and π_ref stay --init's. (default: a fresh V(s), the paper's "
        "restart)", show_default=False)] = None,
    seed: TrainSeedOpt = 0, name: NameOpt = None, fmt: CreatedFormatOpt = "table",
    store: StoreOpt = None,
) -> None:
    """KL-regularised PPO (Eq. 7) from a BC policy -> a policy (pi1_star, …)."""
    from irpo_train.envs.ray_cluster import WorkerLost
    from irpo_train.loop.train import train_ppo_from

    s = _open(store)
    try:
        rec = train_ppo_from(s, init, task, name=name, preset=preset, kl_coef=lam,
                             kl_reduction=kl_reduction, total_timesteps=steps,
                             kl_schedule=kl_schedule, value_warmup_steps=warmup,
                             learning_rate=lr, n_envs=envs, env_processes=env_processes,
                             checkpoint_every=checkpoint_every, seed=seed,
                             select_every=select_every, select_by=select_by,
                             select_goals=select_goals or train_goals,
                             log_std_floor=log_std_floor, select_workers=workers,
                             resume=resume, notify=lambda m: err_console.print(m),
                             train_goals=train_goals, log=log, executor=executor,
                             value_from=value_from, callback=_ppo_bar())
    except (KeyboardInterrupt, WorkerLost) as stop:
        again = " ".join(["irpo-data", *(shlex.quote(a) for a in sys.argv[1:] if a != "--resume")])
        _stopped(stop, f"continue from the last checkpoint with: {again} --resume")
    card = rec.card
    if fmt == "json":
        emit_record(policy_record(rec), "json")
        return
    preset = (f"preset {card['preset']}" if card.get("preset") else
              "the trainer's default settings (the task card has no PPO preset)")
    console.print(f"{rec.name} {rec.id}  (KL-PPO from {card['init'][:12]}, {preset}, "
                  f"λ={card['lambda']['value']} ({card['lambda']['reduction']} over action "
                  "dims))")


def _stopped(stop: BaseException, resume_with: str) -> NoReturn:
    """A training stopped by Ctrl-C (exit 130) or by a Ray worker lost (its exit code): one line
    on stderr that says which and how to continue, ``resume_with``."""
    from irpo_train.envs.ray_cluster import WorkerLost

    lost = isinstance(stop, WorkerLost)
    sys.stderr.write(f"{f'error: {stop}' if lost else 'interrupted'}; {resume_with}\n")
    raise SystemExit(stop.exit_code if lost else 130) from None


def _ppo_bar(label: str = "PPO"):
    from irpo_train.base.progress import ProgressCallback

    return ProgressCallback(lambda total: open_bar(label, total, "steps"))


def eval_(
    policy: Annotated[str, typer.Option("--policy", help="A stored policy (name, id or prefix), "
                                        "or the path of a policy folder copied out of a store "
                                        "(evaluated without a store; nothing recorded).")],
    card: CardOpt = None,
    trust: TrustOpt = False,
    task: PolicyTaskOpt = None,
    goals: Annotated[str | None, typer.Option(
        "--goals", help=GOALS_HELP + " (default: every cell of a grid of at most 256, else "
        "sample:256, seeded by --seed, which it says on stderr: Reach's 4,096 cells are "
        "sampled; a task of one cell: sample:10, ten episodes of its goal)",
        show_default=False)] = None,
    workers: WorkersOpt = 1, seed: SeedOpt = 0,
    fmt: FormatOpt = "table", out: OutOpt = None, store: StoreOpt = None,
) -> None:
    """Deterministic rollouts: success rate, failure rate (episodes that ended without success
    before the time limit, such as a crash), return and length (mean ± std), kept in the store
    as an evaluation record (`sql "SELECT * FROM evals"`); on a task without success (one cell,
    measured by its return), the return and length."""
    from irpo_cli.output import output_target
    from irpo_train.loop.train import evaluate_policy, evaluate_policy_folder

    if "/" in policy or Path(policy).is_dir():  # a policy folder outside the store
        if out is not None:
            output_target(Path(out))
        result = evaluate_policy_folder(policy, goals, task=task, seed=seed, workers=workers,
                                        reporter=_Bars())
        emit_record(_shown_metrics(result, fmt), fmt, out, title=f"eval of {policy}")
        return
    s = _open(store)
    if out is not None:  # refused before the episodes, not after them
        output_target(s.refuse_inside(out, "evaluation"))
    result = evaluate_policy(s, policy, task, goals, seed=seed, workers=workers,
                             reporter=_Bars())
    emit_record(_shown_metrics(result, fmt), fmt, out, title=f"eval of {policy}")


def _shown_metrics(result: dict, fmt: str) -> dict:
    """An evaluation as a table shows it: without the success and failure rates where no
    episode reported success (a task measured by its return), which the other formats give as
    null."""
    if fmt != Format.table or result.get("success_rate") is not None:
        return result
    return {k: v for k, v in result.items() if k not in ("success_rate", "failure_rate")}


def policies(fmt: FormatOpt = "table", out: OutOpt = None, store: StoreOpt = None) -> None:
    """A table of policies and what they came from (whole ids in csv, json and parquet)."""
    s = _open(store)
    cut = short if fmt == Format.table else (lambda x: x)
    index = s.name_index(policies=False)
    rows = [{"name": r.name, "names": list(r.names), "id": cut(r.id), "task": r.task,
             "algo": r.card.get("algo"),
             "dataset": cut(r.card.get("dataset")),
             "dataset_name": (index.get(r.card.get("dataset")) or [None])[0],
             "reference": cut(r.card.get("reference")),
             "created": r.card.get("created", "")[:19]}
            for r in s.policies.list(warn=lambda line: err_console.print(f"warning: {line}"))]
    emit_rows(rows, fmt, out)


def _notify(message: str) -> None:
    notice(f"-- {message}")


class _Bars:
    """Progress on stderr (:class:`irpo_train.base.progress.Reporter`): bars on a terminal, a line
    every few seconds elsewhere."""

    def rollout(self, label: str, total: int, task=None):
        return rollout_progress(total, label, task)

    def notice(self, line: str) -> None:
        notice(line)

    def play(self, label: str, total: int):
        return play_progress(total, label)

    @contextmanager
    def epochs(self, label: str, total: int):
        with bar(label, total, "epochs") as b:

            def update(log) -> None:
                val = "" if log.val_nll is None else f" val nll {log.val_nll:.3f}"
                b.update(log.epoch, f"nll {log.train_nll:.3f}{val}")

            yield update

    def ppo(self, label: str):
        return _ppo_bar(label)


def _c(name: str, *flags: str, note: str = "", show_default: bool = True):
    return option(CYCLE, name, *flags, note=note, show_default=show_default)


def cycle(
    card: CardOpt = None,
    trust: TrustOpt = False,
    task: Annotated[str | None, _c("task", "--task", note="Required unless --resume.",
                                   show_default=False)] = None,
    iterations: Annotated[int, _c("iterations", "--iterations")] = default(CYCLE, "iterations"),
    start: Annotated[str | None, _c("start", "--from")] = None,
    f: Annotated[str | None, _c("f", "--f", show_default=False)] = None,
    lam: Annotated[str | None, _c("kl_coef", "--lambda", note="Comma-separated; in nats per "
                                  "action dimension (the preset's KL reduction: mean). "
                                  + preset_note("kl_coef"),
                                  show_default=False)] = None,
    ppo_steps: Annotated[int, _c("total_timesteps", "--ppo-steps", "--steps")
                         ] = default(CYCLE, "total_timesteps"),
    preset: Annotated[str | None, _c("preset", "--preset", show_default=False)] = None,
    ppo_lr: Annotated[float | None, _c("learning_rate", "--ppo-lr", "--lr", show_default=False)
                      ] = None,
    value_warmup: Annotated[int | None, _c("value_warmup_steps", "--value-warmup")
                            ] = default(CYCLE, "value_warmup_steps"),
    envs: Annotated[int | None, _c("envs", "--envs", show_default=False)] = None,
    env_processes: Annotated[int | None, _c("env_processes", "--env-processes",
                                            show_default=False)] = None,
    checkpoint_every: Annotated[int | None, _c("checkpoint_every", "--checkpoint-every",
                                               show_default=False)] = None,
    ppo_goals: Annotated[str, _c("ppo_goals", "--ppo-goals")] = default(CYCLE, "ppo_goals"),
    select_every: Annotated[int, _c("select_every", "--select-every")
                            ] = default(CYCLE, "select_every"),
    select_goals: Annotated[str, _c("select_goals", "--select-goals")
                            ] = default(CYCLE, "select_goals"),
    select_by: Annotated[str | None, _c("select_by", "--select-by", show_default=False)
                         ] = None,
    log_std_floor: Annotated[float | None, _c("log_std_floor", "--log-std-floor",
                                              show_default=False)] = None,
    ppo_start: Annotated[str, _c("ppo_start", "--ppo-start")] = default(CYCLE, "ppo_start"),
    bc_epochs: Annotated[int | None, _c("bc_epochs", "--bc-epochs", note="(reach: 10)",
                                        show_default=False)] = None,
    goals: Annotated[str, _c("goals", "--goals", note="grid, sample:N or keys:a,b,…")
                     ] = default(CYCLE, "goals"),
    rollout_goals: Annotated[str, _c("rollout_goals", "--rollout-goals")
                             ] = default(CYCLE, "rollout_goals"),
    rollout_steps: Annotated[int | None, _c("rollout_steps", "--rollout-steps",
                                            show_default=False)] = None,
    workers: Annotated[int, _c("workers", "--workers")] = default(CYCLE, "workers"),
    seed: Annotated[int, _c("seed", "--seed", note="(iteration k: seed + k)")
                    ] = default(CYCLE, "seed"),
    executor: Annotated[str, _c("executor", "--executor")] = default(CYCLE, "executor"),
    device: Annotated[str, _c("device", "--device")] = default(CYCLE, "device"),
    resume_run: Annotated[str | None, typer.Option(
        "--resume", help="Continue RUN (run-N or a run's tag) where it stopped, inside a PPO "
        "step too; the other options are the run's own.", show_default=False)] = None,
    fmt: CreatedFormatOpt = "table",
    store: StoreOpt = None,
) -> None:
    """Algorithm 1: K × (BC → KL-PPO → rollout → boost), each step a pinned artifact."""
    from irpo_data.base.errors import InvalidData
    from irpo_train.envs.ray_cluster import WorkerLost
    from irpo_train.loop.cycle import new_run, resume
    from irpo_train.task.cycle_config import CycleConfig

    s = _open(store)
    if resume_run is None:
        if task is None:
            raise InvalidData("--task is required (or --resume RUN)")
        config = CycleConfig(task=task, iterations=iterations, start=start, f=f,
                             kl_coef=None if lam is None else comma_list(
                                 lam, float, "--lambda", "one λ or one per iteration"),
                             total_timesteps=ppo_steps,
                             preset=preset,
                             envs=envs, env_processes=env_processes,
                             checkpoint_every=checkpoint_every, ppo_goals=ppo_goals,
                             value_warmup_steps=value_warmup, learning_rate=ppo_lr,
                             bc_epochs=bc_epochs,
                             select_every=select_every, select_goals=select_goals,
                             select_by=select_by, log_std_floor=log_std_floor,
                             ppo_start=ppo_start, goals=goals,
                             rollout_goals=rollout_goals, rollout_steps=rollout_steps,
                             workers=workers, seed=seed, device=device, executor=executor)
        plan = config.check()
        run_id = new_run(s, config, plan)
    else:
        run_id, plan = resume_run, None  # its record is checked as it is read
    notice(f"run {run_id}")
    try:
        resume(s, run_id, notify=_notify, progress=_Bars(), plan=plan)
    except (KeyboardInterrupt, WorkerLost) as stop:
        _stopped(stop, f"continue with: irpo-data cycle --resume {run_id}"
                 + (f" --store {shlex.quote(s.location)}" if store else ""))
    if fmt == "json":
        run = s.run(run_id)
        emit_record({"kind": "run", "id": run_id, "status": run.get("status"),
                     "steps": len(run.get("steps", [])), "report": f"irpo-data report {run_id}"},
                    "json")
    else:
        console.print(f"run {run_id} finished; `irpo-data report {run_id}`")


def report(
    run: Annotated[str, typer.Argument(help="A run (run-N or a run's tag), or a version or a "
                                       "policy (its lineage).", metavar="RUN",
                                       show_default=False)],
    plots: Annotated[str | None, typer.Option(
        "--plots", help="Folder for the PNG plots of a run (none unless given).",
        show_default=False)] = None,
    html: Annotated[str | None, typer.Option(
        "--html", help="Folder for the HTML report: index.html with its PNGs beside it, "
        "fetching nothing else (none unless given).", show_default=False)] = None,
    overwrite: Annotated[bool, typer.Option(
        "--overwrite", help="Write the page or plots into a folder that holds files irpo-data "
        "did not write (they are kept; ones of the same name replaced). Without it such a "
        "folder is refused; a folder of an earlier page is drawn again either way.")] = False,
    fmt: FormatOpt = "table", out: OutOpt = None, store: StoreOpt = None,
) -> None:
    """Per iteration: demos (quantity, length, cells with a successful demo, coverage) and the
    success, return and length of π_k^0 and π_k*; for a version or a policy, the versions of
    its lineage. --html writes the whole page (lineage graph, coverage maps, difficulty,
    learning curves, evaluations, the commands that make it again)."""
    from irpo_cli.output import output_target
    from irpo_data.base.errors import InvalidData
    from irpo_train.report.report import plot_report, terminal_rows
    from irpo_train.report.report import report as build

    s = _open(store)
    kind, target = s.find(run)
    if plots and kind != "run":
        raise InvalidData(f"--plots draws a run's iterations; {run!r} is a {kind} (--html "
                          "draws its lineage)")
    if html:
        from irpo_train.report.report_page import check_folder

        check_folder(s, html, overwrite)  # before any work
    if plots:
        from irpo_data.base.outputs import OutputFolder

        OutputFolder(plots, "report plots", overwrite=overwrite, store=s.root)  # checked first
    if out is not None:
        output_target(s.refuse_inside(out, "report"))
    records = build(s, run)
    if fmt == Format.table:
        emit_rows(terminal_rows(records), fmt, out, title=f"report of {run}")
    else:
        emit_rows(records, fmt, out)
    if plots:
        for p in plot_report(s, target, records, plots, overwrite):
            notice(f"wrote {p}")
    if html:
        from irpo_train.report.report_page import html_report

        notice(f"wrote {html_report(s, run, html, overwrite)}")


def quickstart(store: StoreOpt = None) -> None:
    """The README's main job: a small IRPO cycle on Reach, then its report table, plots and
    HTML page (in the store's reports/RUN/)."""
    from irpo_data import init_store
    from irpo_train.loop.cycle import new_run, quickstart_config, resume
    from irpo_train.report.report import report as build
    from irpo_train.report.report import terminal_rows
    from irpo_train.report.report_page import html_report

    s = init_store(store)
    config = quickstart_config()
    plan = config.check()
    run_id = new_run(s, config, plan)
    warmup, steps = config.ppo_env_steps(1, plan.task)
    notice(f"store {s.location}; run {run_id}: Reach, {config.iterations} iterations, "
           f"goals {config.goals}; PPO {steps:,} env steps each ({warmup:,} of value warm-up, "
           f"then {config.total_timesteps:,})")
    resume(s, run_id, notify=_notify, progress=_Bars(), plan=plan)
    records = build(s, run_id)
    emit_rows(terminal_rows(records), "table", title=f"report of {run_id}")
    page = html_report(s, run_id, s.root / "reports" / run_id)
    for png in sorted(page.parent.glob("*.png")):
        notice(f"wrote {png}")
    console.print(f"report: {page}")


def register(app: typer.Typer) -> None:
    app.command()(demos)
    app.command()(rollout)
    app.add_typer(train_app, name="train")
    app.command("eval")(eval_)
    app.command()(policies)
    app.command()(cycle)
    app.command()(report)
    app.command()(quickstart)
