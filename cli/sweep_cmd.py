"""``irpo-data sweep``: a grid of whole runs (seeds × λ × arm) as Ray tasks into one store, then
their comparison table (:func:`irpo_train.studies.sweep.sweep`)."""

from __future__ import annotations

from typing import Annotated

import typer

from irpo_cli.options import comma_list, open_named, store_option
from irpo_cli.output import FormatOpt, OutOpt, emit_rows, notice


def sweep(
    task: Annotated[str, typer.Option("--task", help="The task of every run.")] = "reach",
    seeds: Annotated[str, typer.Option("--seeds", help="Seeds, comma-separated.")] = "0",
    lambdas: Annotated[str, typer.Option(
        "--lambdas", help="λ values, comma-separated: IRPO's at every iteration and the "
        "fixed-KL arm's.")] = "0.1",
    arms: Annotated[str, typer.Option(
        "--arms", help="irpo (the cycle) and/or fixed (fixed-KL PPO from π_1^0 at the same "
        "PPO env steps), comma-separated.")] = "irpo,fixed",
    iterations: Annotated[int, typer.Option("--iterations", help="IRPO's iterations K; the "
                                            "fixed arm trains K × --ppo-steps.")] = 2,
    goals: Annotated[str, typer.Option(
        "--goals", help="Goals of the demonstrator, the rollouts and every evaluation.")
        ] = "sample:64",
    ppo_steps: Annotated[int, typer.Option("--ppo-steps", help="PPO env steps per IRPO "
                                           "iteration.")] = 50_000,
    value_warmup: Annotated[int | None, typer.Option(
        "--value-warmup", help="Value warm-up env steps of each PPO run. (default: the "
        "preset's)", show_default=False)] = None,
    preset: Annotated[str | None, typer.Option(
        "--preset", help="The task card's PPO preset. (default: the card's)",
        show_default=False)] = None,
    ppo_lr: Annotated[float | None, typer.Option(
        "--ppo-lr", help="PPO's learning rate. (default: the preset's)", show_default=False)
        ] = None,
    envs: Annotated[int | None, typer.Option(
        "--envs", help="PPO's envs. (default: the preset's)", show_default=False)] = None,
    env_processes: Annotated[int | None, typer.Option(
        "--env-processes", help="Processes PPO's envs step in, on the run's node; its Ray "
        "task takes as many CPUs. (default: the preset's)", show_default=False)] = None,
    select_every: Annotated[int, typer.Option(
        "--select-every", help="Keep PPO's best checkpoint, scored every N env steps; 0 "
        "keeps the last.")] = 25_000,
    select_goals: Annotated[str, typer.Option(
        "--select-goals", help="Goals that score the checkpoints.")] = "sample:128",
    bc_epochs: Annotated[int | None, typer.Option(
        "--bc-epochs", help="BC epochs. (default: the task card's)", show_default=False)
        ] = None,
    ppo_start: Annotated[str, typer.Option(
        "--ppo-start", help="IRPO's PPO from iteration 2 on: restart (the paper: a fresh "
        "V(s)) or continue (V(s) from the previous iteration's π*).")] = "restart",
    workers: Annotated[int, typer.Option(
        "--workers", help="Env processes of each run's rollouts and evaluations.")] = 1,
    name: Annotated[str | None, typer.Option(
        "--name", help="The sweep's name, the prefix of its runs' names. (default: sweep- and "
        "a key of the settings: the same command finds the same runs)", show_default=False)
        ] = None,
    executor: Annotated[str, typer.Option(
        "--executor", help="ray (each run a Ray task: a local Ray, or the cluster RAY_ADDRESS "
        "names) or local (one after another here).")] = "ray",
    fmt: FormatOpt = "table",
    out: OutOpt = None,
    store: Annotated[str | None, store_option("that every run writes into: one every node "
                                              "sees")] = None,
) -> None:
    """Run seeds × λ × arm whole runs into one store (finished ones are found, unfinished ones
    resume), then print their comparison table: a row per run and the mean over seeds."""
    from irpo_cli.output import output_target
    from irpo_train.studies.sweep import SweepConfig
    from irpo_train.studies.sweep import sweep as run_sweep

    config = SweepConfig(task=task, seeds=comma_list(seeds, int, "--seeds"),
                         lambdas=comma_list(lambdas, float, "--lambdas"),
                         arms=comma_list(arms, str, "--arms"), iterations=iterations, goals=goals,
                         ppo_steps=ppo_steps, value_warmup_steps=value_warmup, preset=preset,
                         learning_rate=ppo_lr, envs=envs, env_processes=env_processes,
                         select_every=select_every, select_goals=select_goals,
                         bc_epochs=bc_epochs, ppo_start=ppo_start, workers=workers, name=name)
    s = open_named(store)
    if out is not None:  # refused before the runs, not after them
        output_target(s.refuse_inside(out, "sweep table"))
    result = run_sweep(s, config, executor=executor, notify=notice)
    emit_rows(result.rows(), fmt, out, title=f"sweep {result.name}")
    result.raise_if_failed()
