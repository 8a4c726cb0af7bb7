"""The task cards (one TOML per task), installed as ``irpo_data.cards``."""
