"""The code a task card names, followed only where it is trusted.

A card names code as ``module:Class``: its env (``entry_point``), its demonstrators
(``[demonstrators]``) and its play actor (``play``). A card is data — a store copied from
someone else, or a package's card, must not run code by being read — so a target is imported
only when one of these holds:

- the card is the project's own (shipped in the package, or from the ``IRPO_TASKS`` folder the
  user set), or the target is a class of the project's own tasks (``irpo_train.tasks``);
- the card is offered by an installed package and names code of that same package (installing
  the package was the trust);
- the command was given ``--trust-card-code`` (:func:`trust_card_code`, which sets
  :data:`TRUST_VARIABLE` so that worker processes inherit it), as Hugging Face datasets'
  ``trust_remote_code``.

Even then the module is never imported from the working folder (``''`` and the current folder
are taken off ``sys.path`` for the import), and what it names must be a class of the right kind
(a ``gymnasium.Env`` for an env; a class with ``reset`` and ``__call__`` for a demonstrator or a
play actor): ``os:abort`` or ``cProfile:main`` is refused, not called.
"""

from __future__ import annotations

import contextlib
import importlib
import importlib.util
import os
import sys
from collections.abc import Iterator
from typing import Literal

import gymnasium as gym

from irpo_data.base.errors import InvalidData
from irpo_data.task.card import TaskCard, card_package, card_source

Kind = Literal["env", "demonstrator", "play"]
TRUST_VARIABLE = "IRPO_TRUST_CARD_CODE"
OWN_PACKAGE = "irpo_train.tasks"


def trust_card_code() -> None:
    """Let this process (and the workers it starts) import the code that any card names."""
    os.environ[TRUST_VARIABLE] = "1"


def trusting() -> bool:
    return os.environ.get(TRUST_VARIABLE) == "1"


def card_class(card: TaskCard, label: str, target: str, kind: Kind) -> type:
    """The class ``target`` (``module:Class``) that ``card`` names as its ``label``, imported
    only where trusted (see the module's docstring); every refusal is one line."""
    module, _, attr = target.partition(":")
    why = _untrusted(card, module)
    if why is not None:
        raise InvalidData(f"task {card.name!r} ({why}) names code for its {label}: {target}; "
                          "a card is data and is not run unless you trust it: pass "
                          "--trust-card-code (or set IRPO_TRUST_CARD_CODE=1)")
    with _without_working_folder():
        try:
            if importlib.util.find_spec(module.partition(".")[0]) is None:
                raise ModuleNotFoundError(module)
            found = getattr(importlib.import_module(module), attr)
        except (ImportError, AttributeError) as e:
            raise InvalidData(f"task {card.name!r}: its {label} {target} cannot be imported "
                              f"here ({type(e).__name__}: {e}); the working folder is never "
                              "searched") from None
    _check_kind(card, label, target, found, kind)
    return found


def _untrusted(card: TaskCard, module: str) -> str | None:
    """None when ``card``'s code in ``module`` may be imported, else where the card is from."""
    if trusting() or module == OWN_PACKAGE or module.startswith(OWN_PACKAGE + "."):
        return None
    source = card_source(card.name)
    if source == "built-in":
        return None
    package = card_package(card.name)
    if source.startswith("package ") and package is not None:
        if module.partition(".")[0] == package.partition(".")[0]:
            return None
        return f"offered by the package {package}, naming another package's code"
    return f"its card is from {source}"


def _check_kind(card: TaskCard, label: str, target: str, found: object, kind: Kind) -> None:
    if not isinstance(found, type):
        raise InvalidData(f"task {card.name!r}: its {label} {target} is not a class "
                          f"({type(found).__name__}); refused")
    if kind == "env":
        if not issubclass(found, gym.Env):
            raise InvalidData(f"task {card.name!r}: its {label} {target} is not a "
                              "gymnasium.Env class; refused")
    elif not (callable(getattr(found, "reset", None)) and "__call__" in _attributes(found)):
        raise InvalidData(f"task {card.name!r}: its {label} {target} is not an actor class "
                          "(reset() and __call__(obs)); refused")


def _attributes(cls: type) -> set[str]:
    return {name for klass in cls.__mro__ if klass is not object for name in vars(klass)}


@contextlib.contextmanager
def _without_working_folder() -> Iterator[None]:
    """``sys.path`` without ``''`` and the current folder, for the length of an import."""
    here = os.path.realpath(os.getcwd())
    saved = list(sys.path)
    sys.path[:] = [p for p in saved if p and os.path.realpath(p) != here]
    try:
        yield
    finally:
        sys.path[:] = saved
