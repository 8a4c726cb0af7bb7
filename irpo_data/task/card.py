"""Task cards and goal grids.

A task card (``datasets/<task>.toml``) names the environment, the goal field of the observation,
the goal grid, the default indicator f and the trainers' hyperparameters. The grid is what boost
keys on: a goal g is snapped to the cell whose centre is nearest on every axis, and the cell's
``goal_key`` is its row-major index over the axes (paper App. F, Table 5).
"""

from __future__ import annotations

import math
import os
import re
import tomllib
from dataclasses import dataclass, field
from functools import cache
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING, Any

from irpo_data.base.errors import InvalidData, UnknownTask

if TYPE_CHECKING:
    import numpy as np

TASK_NAME = re.compile(r"[a-z][a-z0-9_\-]{0,63}")
# The card's own keys; [bc] and [ppo] belong to the trainers, which check theirs when they read
# them (irpo_train.loop.train.bc_config, ppo_config).
CARD_KEYS: dict[str, type | tuple[type, ...]] = {
    "name": str, "env_id": str, "description": str, "goal_field": str, "default_f": str,
    "default_key": str, "max_episode_steps": int, "entry_point": str, "demonstrator": str,
    "demonstrators": dict, "policy_net": list, "grid": list, "difficulty": dict, "bc": dict,
    "ppo": dict, "success": dict, "relabel": dict, "play": str,
}
REQUIRED_KEYS = ("name", "env_id")
AXIS_KEYS = {"name": str, "start": (int, float), "step": (int, float), "count": int}
MAX_GRID_CELLS = 10_000_000
"""The most goal cells a card's grid may have (attitude has 50,715): per-cell arrays (coverage,
plots, goal sets) are allocated from it."""
MAX_EPISODE_STEPS = 10_000_000
CARD_MAX_BYTES = 1 << 20
"""The largest card file read (the shipped ones are about 3 KB)."""
ENV_ID = re.compile(r"[A-Za-z0-9_][\w.\-/]{0,199}")
"""A Gymnasium id as a card may name it: no ``module:`` prefix (``gym.make`` would import that
module), no spaces."""


@dataclass(frozen=True)
class Axis:
    """One goal dimension: the cell centres are ``start + i * step`` for ``i < count``."""

    name: str
    start: float
    step: float
    count: int

    @property
    def values(self) -> np.ndarray:
        import numpy as np

        return self.start + self.step * np.arange(self.count)

    @property
    def low(self) -> float:
        """The lower edge of the first cell."""
        return self.start - self.step / 2

    @property
    def high(self) -> float:
        """The upper edge of the last cell."""
        return self.start + self.step * (self.count - 0.5)


@dataclass(frozen=True)
class GoalGrid:
    axes: tuple[Axis, ...]

    @property
    def size(self) -> int:
        """Number of cells (4096 for reach, 50715 for attitude)."""
        return math.prod(a.count for a in self.axes)

    @property
    def shape(self) -> tuple[int, ...]:
        return tuple(a.count for a in self.axes)

    def cell_index(self, goals: np.ndarray) -> np.ndarray:
        """Per-axis cell indices (N, d) of goals (N, d), clipped to the grid."""
        import numpy as np

        goals = np.asarray(goals, dtype=np.float64).reshape(-1, len(self.axes))
        starts = np.array([a.start for a in self.axes])
        steps = np.array([a.step for a in self.axes])
        counts = np.array([a.count for a in self.axes])
        return np.clip(np.rint((goals - starts) / steps), 0, counts - 1).astype(np.int64)

    def goal_key(self, goals: np.ndarray) -> np.ndarray:
        """The row-major cell index of each goal, after :meth:`check` has accepted them."""
        import numpy as np

        return np.ravel_multi_index(self.cell_index(goals).T, self.shape).astype(np.int64)

    def centers(self, keys: np.ndarray | None = None) -> np.ndarray:
        """Cell centres (N, d) of ``keys`` (all cells in key order when None)."""
        import numpy as np

        keys = np.arange(self.size) if keys is None else np.asarray(keys, dtype=np.int64)
        idx = np.unravel_index(keys, self.shape)
        return np.stack([a.start + a.step * i for a, i in zip(self.axes, idx, strict=True)], 1)

    def check(self, goals: np.ndarray, what: str = "goal") -> None:
        """Refuse goals outside the grid's cells, saying which goal, axis and by how much."""
        import numpy as np

        goals = np.asarray(goals, dtype=np.float64)
        if goals.ndim != 2 or goals.shape[1] != len(self.axes):
            raise InvalidData(
                f"{what}s have shape {goals.shape}, the grid has {len(self.axes)} axes "
                f"({', '.join(a.name for a in self.axes)})"
            )
        if not np.isfinite(goals).all():
            row = int(np.flatnonzero(~np.isfinite(goals).all(1))[0])
            raise InvalidData(f"{what} {row} is not finite: {goals[row].tolist()}")
        tol = 1e-6
        for j, axis in enumerate(self.axes):
            below = axis.low - tol - goals[:, j]
            above = goals[:, j] - axis.high - tol
            for gap, side in ((below, "below"), (above, "above")):
                bad = np.flatnonzero(gap > 0)
                if bad.size:
                    i = int(bad[np.argmax(gap[bad])])
                    raise InvalidData(
                        f"{what} {i} is off the grid: {axis.name}={goals[i, j]:.6g} is "
                        f"{gap[i] + tol:.4g} {side} the grid's range "
                        f"[{axis.low:.6g}, {axis.high:.6g}] ({bad.size} {what}s off the grid)"
                    )


@dataclass(frozen=True)
class TaskCard:
    """What the data layer needs of a task; ``raw`` keeps the whole card for the trainers."""

    name: str
    env_id: str
    goal_field: str | None
    default_f: str
    default_key: str
    grid: GoalGrid | None
    difficulty_x0: tuple[float, ...] | None = None
    difficulty_alpha: tuple[float, ...] | None = None
    entry_point: str | None = None
    """``module:Class`` of the env when the project defines it (else Gymnasium's ``env_id``)."""
    max_episode_steps: int | None = None
    demonstrators: dict[str, str] = field(default_factory=dict)
    """Demonstrator name -> ``module:Class`` (the MuJoCo tasks' D_E is imported data)."""
    raw: dict[str, Any] = field(default_factory=dict, compare=False, repr=False)

    def difficulty(self, goals: np.ndarray) -> np.ndarray | None:
        """Goal difficulty, paper Eq. 11:
        ``d(g) = prod_i alpha_i + (1 - alpha_i) * |g_i - x0_i| / (max_i - min_i)``.
        None when the card defines no difficulty."""
        import numpy as np

        if self.difficulty_x0 is None or self.grid is None:
            return None
        goals = np.asarray(goals, dtype=np.float64).reshape(-1, len(self.grid.axes))
        x0 = np.array(self.difficulty_x0)
        alpha = np.array(self.difficulty_alpha)
        span = np.array([a.step * (a.count - 1) for a in self.grid.axes])
        return np.prod(alpha + (1 - alpha) * np.abs(goals - x0) / span, axis=1)


def cards_dir() -> Path:
    """``IRPO_TASKS`` when set (a folder that must exist), else the cards shipped in the
    package (``datasets/`` of the repository, installed as :mod:`irpo_data.cards`)."""
    if os.environ.get("IRPO_TASKS"):
        folder = Path(os.environ["IRPO_TASKS"])
        if not folder.is_dir():
            raise InvalidData(f"IRPO_TASKS={str(folder)[:200]!r} is not a folder of task "
                              "cards; unset it to use the shipped cards")
        return folder
    try:
        return Path(str(resources.files("irpo_data.cards")))
    except ModuleNotFoundError:  # a bare checkout on sys.path, not installed
        return Path(__file__).resolve().parents[2] / "datasets"


CARD_GROUP = "irpo_data.cards"
"""The entry-point group through which an installed package offers task cards: each entry is
``<task name> = "<package>:<file>.toml"``, a card file shipped inside that package."""

_ADDED: dict[str, tuple[str, TaskCard]] = {}
"""Cards this process was given beyond the built-in ones: task name -> (where from, card)."""

SKIPPED: dict[str, str] = {}
"""Card files and offers this process left out, each with why: ``store <root>: cards/x.toml``
or ``package <entry point>`` -> the one-line reason. A bad card is reported and skipped, like a
damaged record, never a reason for a whole command to fail."""


def list_tasks() -> list[str]:
    """Every task name a card is known for: built-in, added (a file, a store) or offered by an
    installed package."""
    builtin = {p.stem for p in cards_dir().glob("*.toml") if TASK_NAME.fullmatch(p.stem)}
    return sorted(builtin | set(_ADDED) | set(_entry_point_cards()))


def load_task(name: str) -> TaskCard:
    """The task card ``name`` (a name that :func:`list_tasks` lists, never a path): an added
    card, else a built-in one (the package's or ``IRPO_TASKS``), else an installed package's;
    :class:`UnknownTask` lists the known ones, :class:`InvalidData` names a bad key."""
    if isinstance(name, str) and name in _ADDED:
        return _ADDED[name][1]
    if isinstance(name, str) and TASK_NAME.fullmatch(name):
        folder = cards_dir()
        if (folder / f"{name}.toml").is_file():
            return _load_task(str(folder), name)
        offered = _entry_point_cards().get(name)
        if offered is not None:
            return read_card(offered, name)
    known = ", ".join(list_tasks()) or "none"
    raise UnknownTask(f"unknown task {name!r}; known tasks: {known}")


def known_cards() -> list[TaskCard]:
    """Every card :func:`list_tasks` names that loads; the others go to :data:`SKIPPED`."""
    out = []
    for name in list_tasks():
        try:
            out.append(load_task(name))
        except InvalidData as e:
            SKIPPED[f"task {name}"] = str(e)
    return out


def card_source(name: str) -> str:
    """Where the card ``name`` comes from: ``built-in``, ``file …``, ``store …`` or
    ``package …``."""
    if name in _ADDED:
        return _ADDED[name][0]
    if (cards_dir() / f"{name}.toml").is_file():
        return "built-in"
    return f"package {_entry_point_cards()[name]}" if name in _entry_point_cards() else "unknown"


def read_card(path: str | os.PathLike, name: str | None = None,
              follow_links: bool = True) -> TaskCard:
    """A card from a TOML file, checked by the same rules as the built-in ones (its ``name``
    is the task's name; ``name`` given: the two must agree). A FIFO, device or folder is refused
    without blocking, so is a file over :data:`CARD_MAX_BYTES` and, without ``follow_links``,
    a symlink."""
    return card_of_bytes(read_card_bytes(path, follow_links), path, name)


def read_card_bytes(path: str | os.PathLike, follow_links: bool = True) -> bytes:
    """The bytes of a card file (:func:`irpo_data.base.fsutil.read_regular`), or one line."""
    from irpo_data.base.fsutil import NotRegular, read_regular

    try:
        return read_regular(Path(path), CARD_MAX_BYTES, follow_links)
    except NotRegular as e:
        raise InvalidData(f"task card {e}") from None
    except OSError as e:
        raise InvalidData(f"task card {path} cannot be read: {e.strerror or e}") from None


def card_of_bytes(data: bytes, path: str | os.PathLike, name: str | None = None) -> TaskCard:
    """The card that ``data`` (the file at ``path``) holds, checked as :func:`read_card` does."""
    path = Path(path)
    try:
        raw = tomllib.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, tomllib.TOMLDecodeError, RecursionError) as e:
        raise InvalidData(f"task card {path} does not parse: "
                          f"{str(e).splitlines()[0][:200]}") from None
    own = raw.get("name")
    if not isinstance(own, str) or not TASK_NAME.fullmatch(own):
        raise InvalidData(f"task card {path.name}: 'name' must be a task name (a lowercase "
                          f"letter, then letters, digits, '_' or '-'), not {own!r}")
    _check_card(raw, path, name or own)
    return _card_of(raw)


def add_card(card: TaskCard, where: str) -> TaskCard:
    """Make ``card`` known to this process (``where``: what to call its source). A card whose
    name a different card already has (a built-in one, or one added before) is refused."""
    known = card.name in list_tasks()
    if known:
        other = load_task(card.name)
        if other.raw != card.raw:
            raise InvalidData(f"task card {card.name!r} from {where} differs from the "
                              f"{card_source(card.name)} card of that name; rename it")
        if card.name not in _ADDED:
            return other
    _ADDED.setdefault(card.name, (where, card))
    return card


def use_card_file(path: str | os.PathLike) -> TaskCard:
    """:func:`read_card` of ``path``, added for this process (``--card PATH``)."""
    return add_card(read_card(path), f"file {path}")


def use_cards_in(folder: Path) -> dict[str, str]:
    """Add every card of a store's ``cards/`` folder (``irpo-data card add``). A card that does
    not load — unparsable, altered, a symlink (the store never follows one), a FIFO, one that
    clashes with a known card — is skipped: returned as ``cards/<file>`` -> why, and kept in
    :data:`SKIPPED` for ``verify``."""
    problems: dict[str, str] = {}
    if folder.is_symlink() or not folder.is_dir():
        if folder.is_symlink():
            problems["cards"] = "a symlink; the store never follows one"
        return problems
    for path in sorted(folder.iterdir()):
        if path.name.startswith(".") or not path.name.endswith(".toml"):
            continue
        try:
            add_card(read_card(path, path.stem, follow_links=False), f"store {folder.parent}")
        except InvalidData as e:
            problems[f"cards/{path.name}"] = str(e)
    for rel, why in problems.items():
        SKIPPED[f"store {folder.parent}: {rel}"] = why
    return problems


def derived_card(env_id: str) -> TaskCard:
    """A card for a Gymnasium id that no card names: one cell (no grid), f = return, the whole
    set as one cell; its name is the id in lower case (``Pendulum-v1`` -> ``pendulum-v1``)."""
    if not isinstance(env_id, str) or not ENV_ID.fullmatch(env_id):
        raise InvalidData(f"the dataset's env id {str(env_id)[:80]!r} is not a Gymnasium id "
                          "(a 'module:' prefix or odd characters); pass --task or --card")
    name = re.sub(r"[^a-z0-9_\-]+", "-", env_id.lower()).strip("-")[:64] or "env"
    if not name[0].isalpha():
        name = "env-" + name[:59]
    return _card_of({"name": name, "env_id": env_id, "default_f": "return",
                     "default_key": "none",
                     "description": f"derived from the dataset's env spec {env_id}"})


def is_derived(card: TaskCard) -> bool:
    """Whether ``card`` is the one :func:`derived_card` makes of its env id."""
    try:
        return card.raw == derived_card(card.env_id).raw
    except InvalidData:
        return False


def card_text(card: TaskCard) -> str:
    """The TOML of a card of plain keys (what :func:`derived_card` makes)."""
    lines = []
    for key, value in card.raw.items():
        if not isinstance(value, str | int | float) or isinstance(value, bool):
            raise InvalidData(f"task card {card.name!r}: {key!r} cannot be written back")
        lines.append(f"{key} = {_toml_value(value)}")
    return "\n".join(lines) + "\n"


def _toml_value(value: str | int | float) -> str:
    import json

    return json.dumps(value) if isinstance(value, str) else repr(value)


def _entry_point_cards() -> dict[str, Path]:
    """Task name -> card file, of the installed packages' ``irpo_data.cards`` entry points."""
    return {name: path for name, (_, path) in _offered_cards().items()}


def card_package(name: str) -> str | None:
    """The installed package that offers the card ``name`` (its entry point's package), or
    None when no package offers it."""
    offered = _offered_cards().get(name)
    return offered[0] if offered is not None else None


@cache
def _offered_cards() -> dict[str, tuple[str, Path]]:
    """Task name -> (package, card file) of the installed packages' ``irpo_data.cards`` entry
    points. An entry that cannot be resolved (a package that fails to import, a bad value) is
    skipped and kept in :data:`SKIPPED`."""
    from importlib.metadata import entry_points

    out = {}
    for ep in entry_points(group=CARD_GROUP):
        package, _, file = ep.value.partition(":")
        where = f"package entry point {ep.name} = {ep.value[:120]!r}"
        if not (TASK_NAME.fullmatch(ep.name) and file.endswith(".toml")
                and re.fullmatch(r"[\w.]+", package) and re.fullmatch(r"[\w.\-/]+", file)):
            SKIPPED[where] = "not '<task> = <package>:<file>.toml'"
            continue
        try:
            out[ep.name] = (package, Path(str(resources.files(package) / file)))
        except Exception as e:  # an installed package's own import failing: contained
            SKIPPED[where] = f"{type(e).__name__}: {str(e).splitlines()[0][:160] if str(e) else ''}"
    return out


@cache
def _load_task(folder: str, name: str) -> TaskCard:
    return read_card(Path(folder) / f"{name}.toml", name)


def _card_of(raw: dict[str, Any]) -> TaskCard:
    axes = tuple(Axis(a["name"], float(a["start"]), float(a["step"]), int(a["count"]))
                 for a in raw.get("grid", []))
    diff = raw.get("difficulty")
    return TaskCard(
        name=raw["name"],
        env_id=raw["env_id"],
        goal_field=raw.get("goal_field"),
        default_f=raw.get("default_f", "neg_length"),
        default_key=raw.get("default_key", "goal" if axes else "none"),
        grid=GoalGrid(axes) if axes else None,
        difficulty_x0=tuple(diff["x0"]) if diff else None,
        difficulty_alpha=tuple(diff["alpha"]) if diff else None,
        entry_point=raw.get("entry_point"),
        max_episode_steps=raw.get("max_episode_steps"),
        demonstrators=dict(raw.get("demonstrators", {})),
        raw=raw,
    )


def _check_card(raw: dict[str, Any], path: Path, name: str) -> None:
    """Refuse an unknown key, a key of the wrong type, a missing one, naming it and the card."""
    def bad(what: str) -> InvalidData:
        return InvalidData(f"task card {path.name}: {what}")

    for key, value in raw.items():
        if key not in CARD_KEYS:
            raise bad(f"unknown key {key!r}; known: {', '.join(sorted(CARD_KEYS))}")
        if not isinstance(value, CARD_KEYS[key]) or isinstance(value, bool):
            raise bad(f"{key!r} must be {_kind(CARD_KEYS[key])}, not {value!r}")
    for key in REQUIRED_KEYS:
        if key not in raw:
            raise bad(f"{key!r} is missing")
    if raw["name"] != name:
        raise bad(f"name {raw['name']!r} differs from its file name {name!r}")
    for i, axis in enumerate(raw.get("grid", [])):
        if not isinstance(axis, dict) or set(axis) != set(AXIS_KEYS) or not all(
                isinstance(axis[k], t) and not isinstance(axis[k], bool)
                for k, t in AXIS_KEYS.items()):
            raise bad(f"grid axis {i} must have exactly name, start, step and count")
        if axis["count"] < 1 or not axis["step"] > 0:
            raise bad(f"grid axis {axis['name']!r} needs count >= 1 and step > 0")
        if not all(math.isfinite(axis[k]) for k in ("start", "step")):
            raise bad(f"grid axis {axis['name']!r}: start and step must be finite numbers")
    cells = math.prod(a["count"] for a in raw.get("grid", []))
    if cells > MAX_GRID_CELLS:
        raise bad(f"the grid has {cells:.3g} cells, more than the {MAX_GRID_CELLS:,} a card "
                  "may have")
    if not ENV_ID.fullmatch(raw["env_id"]):
        raise bad(f"env_id must be a Gymnasium id (no 'module:' prefix, no spaces: name the "
                  f"env's class in entry_point), not {raw['env_id'][:80]!r}")
    if not 1 <= raw.get("max_episode_steps", 1) <= MAX_EPISODE_STEPS:
        raise bad(f"max_episode_steps must be in 1..{MAX_EPISODE_STEPS:,}")
    diff = raw.get("difficulty")
    if diff is not None and (set(diff) != {"x0", "alpha"} or not all(
            isinstance(diff[k], list) and len(diff[k]) == len(raw.get("grid", []))
            for k in ("x0", "alpha"))):
        raise bad("difficulty needs x0 and alpha, one value per grid axis")
    if diff is not None and not all(
            isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)
            for k in ("x0", "alpha") for x in diff[k]):
        raise bad("difficulty's x0 and alpha must be finite numbers")
    from irpo_data.task.rules import parse_relabel, parse_success

    if "success" in raw:
        parse_success(raw["success"], name)
    if "relabel" in raw:
        parse_relabel(raw["relabel"], name)
    targets = {k: raw[k] for k in ("entry_point", "play") if k in raw}
    for label, target in {**raw.get("demonstrators", {}), **targets}.items():
        if not isinstance(target, str) or not re.fullmatch(r"[\w.]+:\w+", target):
            raise bad(f"{label} must be 'module:Class', not {target!r}")


def _kind(t: type | tuple[type, ...]) -> str:
    names = {str: "a string", int: "an integer", float: "a number", dict: "a table",
             list: "a list"}
    types = t if isinstance(t, tuple) else (t,)
    return " or ".join(names.get(x, x.__name__) for x in types)
