"""irpo-data: versioned demonstration datasets for the IRPO loop (Gong et al., ICML 2024).

>>> import irpo_data
>>> store = irpo_data.open_store("irpo-store")
>>> v = store.get("v3")
>>> arrays = v.to_numpy(["obs", "action"])
"""

from irpo_data.base.errors import IrpoError
from irpo_data.core.episode import Episode
from irpo_data.core.version import Version
from irpo_data.store import Store, init_store, open_store

__all__ = ["Episode", "IrpoError", "Store", "Version", "init_store", "open_store"]
