"""Modules imported on first use, so that commands which never touch step data (``list``,
``show``, ``--help``) start without loading pyarrow and numpy."""

from __future__ import annotations

import importlib
from types import ModuleType
from typing import Any


class LazyModule(ModuleType):
    """A stand-in for the module ``name``: the first attribute read imports it, and every read
    after that is the real module's attribute (``pa = LazyModule("pyarrow")``; ``pa.table``)."""

    def __init__(self, name: str) -> None:
        super().__init__(name)
        self.__dict__["_real"] = None

    def _load(self) -> ModuleType:
        real = self.__dict__["_real"]
        if real is None:
            real = importlib.import_module(self.__name__)
            self.__dict__["_real"] = real
        return real

    def __getattr__(self, attr: str) -> Any:
        return getattr(self._load(), attr)

    def __repr__(self) -> str:
        loaded = "loaded" if self.__dict__["_real"] is not None else "not loaded yet"
        return f"<lazy module {self.__name__!r}, {loaded}>"
