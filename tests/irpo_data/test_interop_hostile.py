"""Hostile and malformed D4RL files: refused in one line before anything is read into the store."""

import h5py
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from irpo_data.errors import InvalidData, IrpoError
from irpo_data.interop.d4rl import import_d4rl
from tests.factories import store_files
from tests.irpo_data.interop_factories import make_d4rl_file


def _write(path, **datasets):
    with h5py.File(path, "w") as f:
        for name, make in datasets.items():
            make(f, name) if callable(make) else f.create_dataset(name, data=make)
    return path


def _valid(n=6):
    return {"observations": np.zeros((n, 3), np.float32), "actions": np.zeros((n, 2), np.float32),
            "rewards": np.zeros(n, np.float32), "terminals": np.eye(1, n, n - 1, bool)[0]}


def _refused(store, path, message):
    before = store_files(store)
    with pytest.raises(InvalidData, match=message):
        import_d4rl(store, path)
    assert store_files(store) == before and store.refs() == {}


def test_data_stored_in_another_file_is_refused(store, tmp_path):
    secret = tmp_path / "secret.bin"
    secret.write_bytes(np.arange(6 * 3, dtype=np.float32).tobytes())
    data = _valid()
    data["observations"] = lambda f, n: f.create_dataset(
        n, (6, 3), "f4", external=[(str(secret), 0, 72)])
    _refused(store, _write(tmp_path / "ext.hdf5", **data), "stored in another file")


def test_a_virtual_dataset_is_refused(store, tmp_path):
    data = _valid()

    def virtual(f, name):
        layout = h5py.VirtualLayout(shape=(6, 3), dtype="f4")
        f.create_virtual_dataset(name, layout)

    data["observations"] = virtual
    _refused(store, _write(tmp_path / "virt.hdf5", **data), "virtual dataset")


def test_an_external_link_is_refused(store, tmp_path):
    other = _write(tmp_path / "other.hdf5", x=np.zeros(6, np.float32))
    data = _valid()
    data["rewards"] = lambda f, n: f.__setitem__(n, h5py.ExternalLink(str(other), "/x"))
    _refused(store, _write(tmp_path / "link.hdf5", **data), "links to another file")


@pytest.mark.parametrize("chunked", [True, False])
def test_a_tiny_file_declaring_a_billion_steps_is_refused_before_allocating(store, tmp_path,
                                                                            chunked):
    data = _valid()
    data["observations"] = lambda f, n: f.create_dataset(
        n, (10**9, 3), "f4", chunks=(1024, 3) if chunked else None)
    path = _write(tmp_path / "huge.hdf5", **data)
    assert path.stat().st_size < 100_000
    _refused(store, path, "the file stores")


@pytest.mark.parametrize("values, message", [
    (np.array([0.0, 0.3, 0, 0, 0, 1]), r"float64 values such as \[0.3\]"),
    (np.array([0, 2, 0, 0, 0, 1]), r"values such as \[2\]"),
    (np.array([b"n", b"y", b"n", b"n", b"n", b"y"]), "holds |S1 data"),
])
def test_terminals_are_bool_or_zero_one(store, tmp_path, values, message):
    data = _valid()
    data["terminals"] = values
    _refused(store, _write(tmp_path / "t.hdf5", **data), message)


@pytest.mark.parametrize("name, value, message", [
    ("observations", np.array([b"abc"] * 6), "holds |S3 data"),
    ("actions", np.zeros(6, dtype=[("a", "f4"), ("b", "i4")]), "holds"),
    ("rewards", np.zeros((6, 3), np.float32), r"shape \(6, 3\)"),
    ("actions", np.zeros(6, np.float32), r"shape \(6,\)"),
])
def test_data_of_the_wrong_kind_is_one_line(store, tmp_path, name, value, message):
    data = _valid()
    data[name] = value
    _refused(store, _write(tmp_path / "k.hdf5", **data), message)


@settings(max_examples=40, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(where=st.floats(0.0, 1.0), value=st.integers(0, 255), width=st.integers(1, 64))
def test_a_corrupted_file_imports_or_is_refused_in_one_line(store, tmp_path, where, value,
                                                            width):
    path = make_d4rl_file(tmp_path, (5, 7, 4), name="c.hdf5")
    data = bytearray(path.read_bytes())
    at = int(where * (len(data) - width))
    data[at:at + width] = bytes([value]) * width
    path.write_bytes(bytes(data))
    before = store_files(store)
    try:
        import_d4rl(store, path)
    except IrpoError as e:
        assert "\n" not in str(e)
        assert store_files(store) == before
