import pytest

import irpo_data


@pytest.fixture
def store(tmp_path):
    """A fresh, empty store per test."""
    return irpo_data.init_store(tmp_path / "store")
