"""The settings of the IRPO cycle (Algorithm 1, :mod:`irpo_train.loop.cycle`):
:class:`CycleConfig`, as a run file records it.

Torch-free, numpy-free, like :mod:`irpo_train.task.ppo_config`: the CLI reads each field's
default and help from this class at start-up; the task, numpy and the indicators are imported
where a method needs them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from irpo_data.base.errors import InvalidData
from irpo_train.base.checks import EXECUTORS
from irpo_train.base.settings import setting
from irpo_train.task.ppo_config import check_log_std_floor, learn_timesteps, warmup_timesteps

if TYPE_CHECKING:
    from irpo_train.task.task import GoalSet, Task

RENAMED = {"lambdas": "kl_coef", "ppo_steps": "total_timesteps",
           "value_warmup": "value_warmup_steps", "ppo_lr": "learning_rate"}
"""A cycle's old field names -> today's (KLPPOConfig's and the cards')."""

PPO_STARTS = ("restart", "continue")
"""How iteration k ≥ 2's PPO starts V(s) (:attr:`CycleConfig.ppo_start`)."""


@dataclass
class CycleConfig:
    """Arguments of a cycle. Budgets default to small values; the paper's are in the cards."""

    task: str = setting("reach", """
        Task card.""")
    iterations: int = setting(3, """
        K, the number of IRPO iterations.""")
    start: str | None = setting(None, """
        D_0: a version (name, id or prefix); None runs the task's demonstrator first.""")
    f: str | None = setting(None, """
        Indicator of boost (default: the task card's).""")
    kl_coef: list[float] | None = setting(None, """
        λ_k (KLPPOConfig.kl_coef) per iteration; one value applies to all, else one per
        iteration; None: the preset's λ at every iteration.""")
    preset: str | None = setting(None, """
        The task card's PPO preset (``paper``, ``authors``, ``tuned``; None: the card's
        default).""")
    total_timesteps: int = setting(20_000, """
        Env steps of each PPO run (``total_timesteps``; the warm-up is included only when the
        preset's warm-up is ``inside``).""")
    value_warmup_steps: int | None = setting(2_048, """
        Value warm-up env steps of each PPO run, small like the PPO budget; a full-size run
        passes its preset's (reach tuned: 50,000; attitude tuned: 100,000), or None for it.""")
    learning_rate: float | None = setting(None, """
        PPO learning rate (None: the preset's).""")
    envs: int | None = setting(None, """
        Parallel PPO environments (None: the preset's).""")
    env_processes: int | None = setting(None, """
        Processes that step them (None: the preset's).""")
    ppo_goals: str = setting("cycle", """
        Where PPO's training episodes take their goals: ``cycle`` (the cells of ``goals``, which
        the cycle also evaluates and rolls out on) or ``env`` (the env's own distribution).""")
    checkpoint_every: int | None = setting(None, """
        Env steps between a PPO run's checkpoints (None: the preset's; 0: none): an interrupted
        run resumes inside its PPO step.""")
    select_every: int = setting(8192, """
        > 0: π_k* is PPO's best checkpoint, scored every this many env steps on ``select_goals``
        (as the authors' EvalCallback, every 8192 steps), π_k^0 the first candidate, so π_k* is
        never worse than π_k^0 on those goals; 0: π_k* is the last.""")
    select_goals: str = setting("cycle", """
        Goals that score the checkpoints; ``cycle``: the cycle's own goals (the cells PPO trains
        on when ``ppo_goals`` is ``cycle``, and that the cycle evaluates).""")
    select_by: str | None = setting(None, """
        What selection ranks the checkpoints by: ``return`` (success rate on ties) or
        ``success`` (mean return on ties). None: the task card's choice, ``select_by`` of its
        PPO table (attitude: success, as the authors' callback; the other tasks: return).""")
    log_std_floor: float | None = setting(None, """
        None: each PPO starts with π_k^0's σ (the paper). A number: PPO first raises the median
        of π's log σ parameters to at least this (π_ref keeps BC's σ), see ``raise_log_std``.""")
    ppo_start: str = setting("restart", """
        How the PPO of iteration k ≥ 2 starts its critic: ``restart`` (the paper: V(s) afresh,
        as at k = 1) or ``continue`` (V(s) from π_{k-1}*, what the last iteration learned).
        The actor and π_ref are π_k^0 either way.""")
    bc_epochs: int | None = setting(None, """
        BC epochs (default: the task card's).""")
    goals: str = setting("sample:256", """
        Goals of the demonstrator, the rollouts and the evaluations.""")
    rollout_goals: str = setting("cycle", """
        Goals of each iteration's rollout D'_k: ``cycle`` (the cycle's goals), ``uncovered``
        (the cells D_{k-1} has no demo for; ``uncovered:N``: N of them), ``worst:N`` (its N
        covered cells of lowest f), or any goals (``grid``, ``keys:…``, ``sample:N`` drawn anew
        each iteration). With any but ``cycle``, π_k* is evaluated apart, on the cycle's goals.""")
    rollout_steps: int | None = setting(None, """
        Env-step budget of each rollout D'_k: its goals are tried in an order shuffled with seed
        + k until this many env steps are spent (the last episode may cross it); π_k* is then
        evaluated apart, on the cycle's goals. None: every rollout goal is tried.""")
    workers: int = setting(1, """
        Environment processes for rollouts, evaluations and PPO's checkpoint scores.""")
    seed: int = setting(0, """
        Seeds goal sampling, episodes and trainers.""")
    device: str = setting("cpu", """
        Torch device of the trainers.""")
    executor: str = setting("local", """
        Where rollouts and PPO's env groups run: ``local`` processes, or ``ray`` (rollouts as
        Ray tasks, each env group an actor; a local Ray, or the cluster ``RAY_ADDRESS`` names).""")

    @classmethod
    def from_record(cls, values: dict[str, Any]) -> CycleConfig:
        """A run file's config; runs written before the names were those of KLPPOConfig
        (``lambdas``, ``ppo_steps``, ``value_warmup``, ``ppo_lr``) read the same."""
        values = {RENAMED.get(k, k): v for k, v in values.items()}
        return cls(**values)

    def select_keys(self, task: Task) -> str:
        """``select_goals`` as PPO's selection takes it (:meth:`select_set`'s spec)."""
        return self.select_set(task, task.goal_set(self.goals, self.seed)).spec

    def select_set(self, task: Task, goals: GoalSet) -> GoalSet:
        """PPO's selection goals: ``select_goals``, or for ``cycle`` the cycle's cells
        (``goals``), at most :data:`SELECT_GOALS_MAX` of them (a sample seeded by the cycle's
        seed), named by their keys."""
        import numpy as np  # here, not above: the CLI reads this module's class at start-up

        from irpo_train.task.task import GoalSet, keys_goals

        if self.select_goals != "cycle":
            return task.goal_set(self.select_goals, self.seed)
        if task.grid is None:  # one goal: its episodes, as many as the cycle's
            return goals
        keys = np.asarray(goals.keys)
        if len(keys) > SELECT_GOALS_MAX:  # a seeded sample of them: scoring stays cheap
            keys = np.sort(np.random.default_rng(self.seed).choice(keys, SELECT_GOALS_MAX,
                                                                   replace=False))
        return GoalSet(keys_goals(keys), self.seed, keys)

    def ppo_overrides(self, k: int) -> dict[str, Any]:
        """This cycle's overrides of the preset's KL-PPO settings for iteration ``k``."""
        return {"kl_coef": self.lam(k), "total_timesteps": self.total_timesteps,
                "value_warmup_steps": self.value_warmup_steps,
                "learning_rate": self.learning_rate,
                "n_envs": self.envs, "env_processes": self.env_processes,
                "seed": self.seed + k, "checkpoint_every": self.checkpoint_every,
                "log_std_floor": self.log_std_floor, "device": self.device}

    def ppo_config(self, k: int, task: Task):
        """The KL-PPO settings of iteration ``k``: the preset with this cycle's overrides."""
        return task.ppo_config(self.preset, **self.ppo_overrides(k))

    def ppo_env_steps(self, k: int, task: Task) -> tuple[int, int]:
        """Iteration ``k``'s PPO in env steps: (value warm-up, all of ``learn()``), as its
        progress counts them (a ``separate`` warm-up comes on top of the PPO steps)."""
        ppo = self.ppo_config(k, task)
        rollout = ppo.n_steps * ppo.n_envs
        return (warmup_timesteps(ppo.value_warmup_steps, rollout),
                learn_timesteps(ppo.total_timesteps, ppo.value_warmup_steps, rollout,
                                ppo.warmup_mode))

    def lam(self, k: int) -> float | None:
        """λ_k as given (None: the preset's; :meth:`ppo_config` resolves it)."""
        if self.kl_coef is None:
            return None
        return self.kl_coef[0] if len(self.kl_coef) == 1 else self.kl_coef[k - 1]

    def check(self) -> CyclePlan:
        """Refuse bad settings before any work; returns the cycle's task and goal sets,
        resolved once for every step of the run."""
        if not isinstance(self.seed, int) or not 0 <= self.seed <= 2**31 - 1:
            raise InvalidData(f"--seed must be between 0 and {2**31 - 1}, got {self.seed}")
        if self.iterations < 1:
            raise InvalidData(f"--iterations must be at least 1, got {self.iterations}")
        if self.kl_coef is not None and len(self.kl_coef) not in (1, self.iterations):
            raise InvalidData(f"give one λ or one per iteration ({self.iterations}), "
                              f"got {len(self.kl_coef)}")
        if self.ppo_goals not in ("cycle", "env"):
            raise InvalidData(f"--ppo-goals must be cycle or env, not {self.ppo_goals!r}")
        if self.select_every < 0:
            raise InvalidData(f"--select-every must be >= 0, got {self.select_every}")
        if self.ppo_start not in PPO_STARTS:
            raise InvalidData(f"--ppo-start must be {' or '.join(PPO_STARTS)}, not "
                              f"{self.ppo_start!r}")
        if self.ppo_start == "continue" and self.iterations < 2:
            raise InvalidData("--ppo-start continue carries V(s) from one iteration to the "
                              "next: it needs --iterations 2 or more")
        from irpo_train.task.task import Task, check_select_by

        check_select_by(self.select_by, self.select_every)
        if self.rollout_steps is not None and self.rollout_steps < 1:
            raise InvalidData(f"--rollout-steps must be at least 1, got {self.rollout_steps}")
        counted = {"worst:": 6, "uncovered:": 10}
        prefix = next((p for p in counted if self.rollout_goals.startswith(p)), None)
        if prefix and not (self.rollout_goals[counted[prefix]:].isdigit()
                           and int(self.rollout_goals[counted[prefix]:]) >= 1):
            raise InvalidData(f"--rollout-goals takes cycle, uncovered, uncovered:N, worst:N "
                              f"(N >= 1) or goals, not {self.rollout_goals!r}")
        from irpo_data.task.indicators import indicator_sql

        check_log_std_floor(self.log_std_floor)
        task = Task.of(self.task)
        bc = task.bc_config(epochs=self.bc_epochs, device=self.device)  # its net, its device
        if bc.epochs < 1:
            raise InvalidData(f"--bc-epochs must be at least 1 (0 trains nothing: π_k^0 would "
                              f"keep its initial weights), got {bc.epochs}")
        for k in range(1, self.iterations + 1):  # refuses bad PPO settings (a budget that is
            self.ppo_config(k, task)               # all warm-up, a λ_k that is not finite, …)
        if self.rollout_goals not in ("cycle", "uncovered") and not prefix:
            task.goal_keys(self.rollout_goals, self.seed)  # refuses bad goals now
        if self.rollout_goals != "cycle" and task.grid is None:
            raise InvalidData(f"--rollout-goals {self.rollout_goals} needs goal cells; task "
                              f"{self.task!r} has a single goal")
        goals = task.goal_set(self.goals, self.seed)
        select = self.select_set(task, goals) if self.select_every else None
        if self.f is not None:
            indicator_sql(self.f)
        if self.executor not in EXECUTORS:
            raise InvalidData(f"unknown executor {self.executor!r}; use {' or '.join(EXECUTORS)}")
        return CyclePlan(self, task, goals, select)


@dataclass(frozen=True)
class CyclePlan:
    """A checked cycle's task and goal sets, resolved once and passed to every step."""

    config: CycleConfig
    task: Task
    goals: GoalSet
    """The cycle's cells: the demonstrator's, the evaluations' and (by default) D'_k's."""
    select: GoalSet | None
    """What PPO's checkpoint selection scores on (None: selection is off)."""


SELECT_GOALS_MAX = 256
"""The most cells of the cycle's own that checkpoint selection scores (the rest: a sample)."""
