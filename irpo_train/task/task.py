"""One task, resolved once per command and passed down: its card and what a run builds from it.

A command names its task once (``--task reach``, or the task its version or policy records);
:meth:`Task.of` turns that name into a :class:`Task`, and the cycle, BC, PPO, checkpoint
selection, rollouts and evaluation take the object: its goal grid, its success rule (the card's),
its BC and PPO settings (``[bc]``, ``[ppo.<preset>]``), its environment and its demonstrators.
Functions that accept a name as well (``Task | str``) resolve it once, at their entry.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from irpo_data.base.errors import InvalidData, SchemaMismatch
from irpo_data.task.card import GoalGrid, TaskCard, load_task
from irpo_train.task.bc_config import BCConfig
from irpo_train.task.ppo_config import KLPPOConfig

if TYPE_CHECKING:
    import gymnasium as gym

    from irpo_train.tasks import Demonstrator


SELECTION_RANKS: tuple[str, ...] = ("return", "success")
"""What checkpoint selection can rank by (:attr:`Task.selection_rank`)."""


def check_rank(rank: object, what: str) -> str:
    """``rank`` when it is one of :data:`SELECTION_RANKS`; else refused in one line that
    begins with ``what`` (the setting's name where the user gave it)."""
    if rank not in SELECTION_RANKS:
        raise InvalidData(f"{what} must be one of {', '.join(SELECTION_RANKS)}, not {rank!r}")
    return rank


def check_select_by(select_by: str | None, select_every: int) -> None:
    """Refuse a selection rank that is not one, or one given with selection off."""
    if select_by is None:
        return
    check_rank(select_by, "--select-by")
    if not select_every:
        raise InvalidData("--select-by ranks checkpoint selection, which --select-every 0 "
                          "turns off")


SINGLE_GOAL_EPISODES = 10
"""Episodes of a single-goal task's one goal that a rollout or evaluation runs by default."""


@dataclass(frozen=True, eq=False)
class GoalSet:
    """The cells a goals spec names, resolved once per command and passed down.

    ``spec`` is the spec as given (what manifests, cards and evaluations record), ``seed`` the
    seed a ``sample:N`` was drawn with, ``keys`` the cells in order (:func:`choose_goals`)."""

    spec: str
    seed: int
    keys: np.ndarray

    def __post_init__(self) -> None:
        keys = np.array(self.keys, dtype=np.int64)  # its own copy, read-only: passed down as
        keys.flags.writeable = False                 # resolved, never changed on the way
        object.__setattr__(self, "keys", keys)

    def __len__(self) -> int:
        return len(self.keys)

    def pinned(self) -> GoalSet:
        """The same cells under a spec any seed reads as them: a ``sample:N`` becomes its
        keys (:func:`keys_goals`); the other specs name the same cells at every seed."""
        if not self.spec.startswith("sample:"):
            return self
        return GoalSet(keys_goals(self.keys), self.seed, self.keys)


def goals_spec(goals: str | GoalSet | None) -> str | None:
    """The spec a record keeps: ``goals`` itself, or the spec a goal set was resolved from."""
    return goals.spec if isinstance(goals, GoalSet) else goals


@dataclass(frozen=True, eq=False)
class Task:
    """A task card and the objects built from it."""

    card: TaskCard

    @classmethod
    def of(cls, task: Task | str) -> Task:
        """``task`` itself, or the task of that name (:func:`irpo_data.task.card.load_task`:
        an unknown name is one line listing the known ones)."""
        return task if isinstance(task, Task) else cls(load_task(task))

    @classmethod
    def of_record(cls, task: Task | str | None, recorded: str | None, what: str) -> Task:
        """The task a command runs on: ``task`` if given, else the one a version or a policy
        records; a ``task`` other than the recorded one is refused (``what``: "version v1 is
        of", "policy pi1_0 was trained for")."""
        resolved = cls.of(task if task is not None else recorded)
        if recorded != resolved.name:
            raise SchemaMismatch(f"{what} task {recorded!r}, not {resolved.name!r}")
        return resolved

    def __repr__(self) -> str:
        return f"Task({self.name!r})"

    def __reduce__(self):  # to a worker process: the name (its card is read there once)
        return (Task.of, (self.name,))

    @property
    def name(self) -> str:
        return self.card.name

    @property
    def grid(self) -> GoalGrid | None:
        """The goal cells (None: a single-goal task)."""
        return self.card.grid

    @property
    def raw(self) -> dict[str, Any]:
        return self.card.raw

    @property
    def default_goals(self) -> str:
        """What a rollout or an evaluation runs when told no goals: every cell of the grid; for
        a task of one cell, :data:`SINGLE_GOAL_EPISODES` episodes of its goal (seeds apart)."""
        return "grid" if self.grid is not None else f"sample:{SINGLE_GOAL_EPISODES}"

    # -- environments and actors ---------------------------------------------------------------

    def make_env(self, **kwargs: Any) -> gym.Env:
        """The task's Gymnasium env (:func:`irpo_train.tasks.make_env`)."""
        from irpo_train.tasks import make_env

        return make_env(self.name, **kwargs)

    def demonstrator(self, name: str = "pid") -> Demonstrator:
        """A fresh demonstrator ``name`` of the task
        (:func:`irpo_train.tasks.make_demonstrator`)."""
        from irpo_train.tasks import make_demonstrator

        return make_demonstrator(self.name, name)

    def check_code(self, demonstrator: str | None = None, play: bool = False) -> Task:
        """Refuse, in one line and before any work, the code of a card that is not trusted or
        not of the right kind (:mod:`irpo_train.tasks.card_code`): its env, and the
        ``demonstrator`` or the play actor a command is about to run. Returns the task."""
        from irpo_train.tasks import registered_card
        from irpo_train.tasks.card_code import card_class

        registered_card(self.name)
        if demonstrator is not None and demonstrator in self.card.demonstrators:
            card_class(self.card, f"demonstrator {demonstrator}",
                       self.card.demonstrators[demonstrator], "demonstrator")
        if play:
            self.play_class()
        return self

    def play_class(self) -> type:
        """The task's play actor class (the card's ``play``), or one line saying it has none."""
        if not self.raw.get("play"):
            raise InvalidData(f"task {self.name!r} has no play actor (play = 'module:Class' in "
                              "its card)")
        from irpo_train.tasks.card_code import card_class

        return card_class(self.card, "play actor", self.raw["play"], "play")

    def spaces(self):
        """(observation space, action space, flat observation size) of the task's env."""
        import gymnasium as gym

        env = self.make_env()
        try:
            return env.observation_space, env.action_space, gym.spaces.flatdim(
                env.observation_space)
        finally:
            env.close()

    # -- goals ---------------------------------------------------------------------------------

    def goal_set(self, goals: str | GoalSet, seed: int = 0, store=None) -> GoalSet:
        """The cells ``goals`` names, drawn with ``seed`` (:func:`choose_goals`; a store for
        the specs that name a version); a goal set already resolved is returned as it is."""
        if isinstance(goals, GoalSet):
            return goals
        return GoalSet(goals, seed, choose_goals(self.card, goals, seed, store))

    def goal_keys(self, goals: str | GoalSet, seed: int = 0, store=None) -> np.ndarray:
        """The cells ``goals`` names (:meth:`goal_set`)."""
        return self.goal_set(goals, seed, store).keys

    def pinned_goals(self, goals: str, seed: int) -> str:
        """``goals`` as any other seed reads them (:meth:`GoalSet.pinned`)."""
        if not goals.startswith("sample:"):
            return goals
        return self.goal_set(goals, seed).pinned().spec

    def goal_centres(self, goals: str | GoalSet | None, seed: int) -> np.ndarray | None:
        """The centres of the cells ``goals`` names (float32), or None (the env draws its own
        goals)."""
        if goals is None:
            return None
        if self.grid is None:
            raise InvalidData(f"task {self.name!r} has one goal: it takes no training goals")
        return self.grid.centers(self.goal_keys(goals, seed)).astype("float32")

    # -- trainer settings ----------------------------------------------------------------------

    def bc_config(self, **overrides: Any) -> BCConfig:
        """The card's Table 7 values (``[bc]``), with ``overrides`` (None values ignored)."""
        names = {f.name for f in dataclasses.fields(BCConfig)}
        values = dict(self.raw.get("bc", {}))
        unknown = sorted(set(values) - names)
        if unknown:
            raise InvalidData(f"task card {self.name!r}, [bc]: unknown key {unknown[0]!r}; "
                              f"known: {', '.join(sorted(names))}")
        check_card_types(values, BCConfig, f"task card {self.name!r}, [bc]")
        values["net_arch"] = list(self.raw.get("policy_net", [256, 256]))
        values["use_sde"] = bool(self.raw.get("ppo", {}).get("use_sde", True))
        return _card_config(BCConfig, values, overrides, f"task card {self.name!r}, [bc]")

    def ppo_presets(self) -> list[str]:
        """The PPO presets of the card (``[ppo.<name>]`` tables)."""
        return [k for k, v in self.raw.get("ppo", {}).items() if isinstance(v, dict)]

    @property
    def selection_rank(self) -> str:
        """What checkpoint selection ranks by (``[ppo] select_by``): ``return`` (the default;
        success rate on ties) or ``success`` (success rate; mean return on ties)."""
        rank = self.raw.get("ppo", {}).get("select_by", "return")
        return check_rank(rank, f"task card {self.name!r}, [ppo] select_by")

    def ppo_config(self, preset: str | None = None, **overrides: Any) -> KLPPOConfig:
        """The card's PPO preset (``[ppo.<preset>]``; None: the card's ``[ppo] preset``), with
        ``overrides`` (None values ignored). A key the config does not have is refused, naming
        it."""
        raw = self.raw.get("ppo", {})
        presets = self.ppo_presets()
        stray = sorted(k for k in raw if k not in ("preset", "use_sde", "select_by")
                       and k not in presets)
        if stray:
            raise InvalidData(f"task card {self.name!r}, [ppo]: unknown key {stray[0]!r}; "
                              "known: preset, use_sde, select_by and one table per preset")
        _ = self.selection_rank  # refuses a bad select_by before any work
        preset = preset or raw.get("preset") or (presets[0] if presets else None)
        if preset is not None and preset not in presets:
            raise InvalidData(f"task {self.name!r} has no PPO preset {preset!r}; its presets: "
                              f"{', '.join(presets) or 'none'}")
        values = dict(raw.get(preset, {})) if preset else {}
        names = {f.name for f in dataclasses.fields(KLPPOConfig)}
        unknown = sorted(set(values) - names)
        if unknown:
            raise InvalidData(f"task card {self.name!r}, [ppo.{preset}]: unknown key "
                              f"{unknown[0]!r}; known: {', '.join(sorted(names))}")
        check_card_types(values, KLPPOConfig, f"task card {self.name!r}, [ppo.{preset}]")
        if "use_sde" in raw:
            values["use_sde"] = bool(raw["use_sde"])
        values["preset"] = preset
        return _card_config(KLPPOConfig, values, overrides,
                            f"task card {self.name!r}, [ppo.{preset}]")


def _card_config(config: type, values: dict[str, Any], overrides: dict[str, Any],
                 where: str) -> Any:
    """``config(**values)`` with ``overrides`` (None values ignored). When the config refuses
    the card's own values too, the refusal names the card's table (``where``); when only the
    overrides make it refuse, it is the config's own."""
    given = {k: v for k, v in overrides.items() if v is not None}
    try:
        return config(**{**values, **given})
    except InvalidData as error:
        try:
            config(**values)
        except InvalidData as card_error:
            reason = str(card_error).removeprefix(f"{config.__name__}: ")
            raise InvalidData(f"{where}: {reason}") from None
        raise error from None


def check_card_types(values: dict[str, Any], config: type, where: str) -> None:
    """Refuse a card value whose type the config's field does not take (a string for a
    number, a float for a count, a number for a flag), naming the key; the config checks the
    ranges itself."""
    hints = typing.get_type_hints(config)
    for key, value in values.items():
        hint = hints.get(key)
        options = typing.get_args(hint) if isinstance(hint, types.UnionType) else (hint,)
        if not any(_takes(option, value) for option in options):
            kinds = " or ".join(_kind_name(option) for option in options)
            raise InvalidData(f"{where}: {key} must be {kinds}, not {value!r}")


def _takes(hint: Any, value: Any) -> bool:
    if hint is type(None):
        return value is None
    if hint is bool:
        return isinstance(value, bool)
    if hint is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if hint is float:
        return isinstance(value, int | float) and not isinstance(value, bool)
    if hint is str or typing.get_origin(hint) is typing.Literal:
        return isinstance(value, str)
    return True  # lists and the rest: the config checks them


def _kind_name(hint: Any) -> str:
    if typing.get_origin(hint) is typing.Literal:
        return "one of " + ", ".join(map(str, typing.get_args(hint)))
    names = {type(None): "absent", bool: "true or false", int: "an integer", float: "a number",
             str: "a string"}
    return names.get(hint, str(hint))


def choose_goals(card: TaskCard, goals: str, seed: int = 0, store=None) -> np.ndarray:
    """``grid``: every cell in key order; ``sample:N``: N distinct cells drawn with ``seed``;
    ``keys:a,b,c``: those cells; with a ``store``, ``uncovered:VERSION`` and
    ``worst:N:VERSION`` (:mod:`irpo_data.ops.goalsets`). Returns goal keys."""
    from irpo_data.ops.goalsets import goal_set_keys, is_goal_set

    if is_goal_set(goals):
        if store is None:
            raise InvalidData(f"--goals {goals!r} names a version; it needs the store")
        keys = goal_set_keys(store, card, goals, seed=seed)
        if keys.size == 0:
            raise InvalidData(f"--goals {goals!r} names no cell: there is nothing to roll out")
        return keys
    if card.grid is None:
        if goals not in ("grid", "single") and not goals.startswith("sample:"):
            raise InvalidData(f"task {card.name!r} has a single goal; use --goals sample:N")
        n = _count(goals) if goals.startswith("sample:") else 1
        return np.arange(n, dtype=np.int64)
    size = card.grid.size
    if goals == "grid":
        return np.arange(size, dtype=np.int64)
    if goals.startswith("sample:"):
        n = _count(goals)
        if not 0 < n <= size:
            raise InvalidData(f"sample size {n} is outside 1..{size} (the grid's cells)")
        return np.sort(np.random.default_rng(seed).choice(size, n, replace=False))
    if goals.startswith("keys:"):
        try:
            keys = np.array([int(k) for k in goals[5:].split(",") if k], dtype=np.int64)
        except ValueError:
            raise InvalidData(f"bad --goals {goals!r}; keys:a,b,… takes cell numbers") from None
        if keys.size == 0 or keys.min() < 0 or keys.max() >= size:
            raise InvalidData(f"goal keys must be in 0..{size - 1}")
        return keys
    raise InvalidData(f"bad --goals {goals!r}; use grid, sample:N or keys:a,b,…")


def keys_goals(keys) -> str:
    """``keys:a,b,c``: the goals spec that :func:`choose_goals` reads back as exactly ``keys``,
    in their order (a sample named by its cells, so that no other seed draws it again)."""
    return "keys:" + ",".join(str(int(k)) for k in keys)


def _count(goals: str) -> int:
    try:
        return int(goals.split(":", 1)[1])
    except ValueError:
        raise InvalidData(f"bad --goals {goals!r}; sample:N takes a number") from None
