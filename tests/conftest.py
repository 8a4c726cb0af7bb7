import os

import pytest

import irpo_data
from irpo_data.task import card


@pytest.fixture
def store(tmp_path):
    """A fresh, empty store per test."""
    return irpo_data.init_store(tmp_path / "store")


@pytest.fixture
def minari_home(tmp_path, monkeypatch):
    """``tmp_path``, with Minari's datasets folder (``$MINARI_DATASETS_PATH``) inside it."""
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    return tmp_path


@pytest.fixture(autouse=True)
def cards_of_this_test_only(monkeypatch):
    """Task cards added during a test (a --card file, a store's cards, one derived on import)
    are known to that test only, as they are to one process."""
    monkeypatch.setattr(card, "_ADDED", {})
    monkeypatch.setattr(card, "SKIPPED", {})
    os.environ.pop("IRPO_TRUST_CARD_CODE", None)  # --trust-card-code sets it for its process
    card._offered_cards.cache_clear()
    yield
    card._offered_cards.cache_clear()
    os.environ.pop("IRPO_TRUST_CARD_CODE", None)


from tests.s3_fixtures import s3_bucket, s3_endpoint, s3_env  # noqa: E402, F401
