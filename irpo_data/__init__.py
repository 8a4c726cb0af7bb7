"""irpo-data: versioned demonstration datasets for the IRPO loop (Gong et al., ICML 2024).

>>> import irpo_data
>>> store = irpo_data.open_store("irpo-store")
>>> v = store.get("v3")
>>> arrays = v.to_numpy(["obs", "action"])

The names below are loaded when first used, so that importing a module of the package (the
CLI's errors, say) does not load pyarrow and numpy with it.
"""

from __future__ import annotations

from importlib import import_module
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from irpo_data.base.errors import IrpoError
    from irpo_data.core.episode import Episode
    from irpo_data.core.version import Version
    from irpo_data.store import Store, init_store, open_store

_WHERE = {"IrpoError": "irpo_data.base.errors", "Episode": "irpo_data.core.episode",
          "Version": "irpo_data.core.version", "Store": "irpo_data.store",
          "init_store": "irpo_data.store", "open_store": "irpo_data.store"}

__all__ = ["Episode", "IrpoError", "Store", "Version", "init_store", "open_store"]


def __getattr__(name: str) -> Any:
    if name in _WHERE:
        value = getattr(import_module(_WHERE[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'irpo_data' has no attribute {name!r}")
