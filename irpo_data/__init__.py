"""irpo-data: versioned demonstration datasets for the IRPO loop (Gong et al., ICML 2024).

>>> import irpo_data
>>> store = irpo_data.open_store("irpo-store")
>>> v = store.get("v3")
>>> arrays = v.to_numpy(["obs", "action"])
"""

from irpo_data.episode import Episode
from irpo_data.errors import IrpoError
from irpo_data.store import Store, init_store, open_store
from irpo_data.version import Version

__all__ = ["Episode", "IrpoError", "Store", "Version", "init_store", "open_store"]
