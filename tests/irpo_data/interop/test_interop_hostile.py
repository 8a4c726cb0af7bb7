"""Hostile and malformed D4RL files: refused in one line before anything is read into the store."""

import os

import h5py
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from irpo_data.base.errors import InvalidData, IrpoError
from irpo_data.interop.d4rl import import_d4rl
from tests.factories import store_files
from tests.irpo_data.interop.interop_factories import make_d4rl_file, make_minari_dataset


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


# -- Minari ---------------------------------------------------------------------------------------


@pytest.fixture
def minari_home(tmp_path, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    return tmp_path


def _edit_metadata(made, **changes):
    import json

    path = made.path / "data" / "metadata.json"
    meta = json.loads(path.read_text())
    meta.update(changes)
    path.write_text(json.dumps(meta))


@pytest.mark.parametrize("backend", ["hdf5", "arrow"])
@pytest.mark.parametrize("changes, message", [
    ({"total_episodes": 1}, "says total_episodes 1, but the data holds 3 episodes"),
    ({"total_episodes": "three"}, "total_episodes is 'three', not a count"),
    ({"data_format": "zarr"}, "data_format 'zarr' is not one Minari reads"),
    ({"total_steps": 10**12}, "its 1,000,000,000,000 steps .total_steps. unpacks to .* more "
                              "than the import limit of 1 GiB"),
    ({"total_steps": 1000}, "says total_steps 1,000, but the data holds 2[0-9] steps"),
    ({"total_steps": 1}, "says total_steps 1, but the data holds more steps"),
    ({"total_steps": -1}, "total_steps is -1, not a count"),
    ({"env_spec": "[" * 100_000 + "]" * 100_000}, "its env_spec is JSON nested"),
])
def test_minari_metadata_that_disagrees_is_refused(store, minari_home, backend, changes,
                                                   message):
    from irpo_data.interop.minari import import_minari

    made = make_minari_dataset(minari_home, 3, backend=backend)
    _edit_metadata(made, **changes)
    before = store_files(store)
    with pytest.raises(InvalidData, match=message):
        import_minari(store, str(made.path))
    assert store_files(store) == before


@pytest.mark.parametrize("backend", ["hdf5", "arrow"])
def test_a_declared_shape_that_is_not_the_data_is_refused(store, minari_home, backend):
    import gymnasium as gym
    from minari.serialization import serialize_space

    from irpo_data.interop.minari import import_minari

    made = make_minari_dataset(minari_home, 3, backend=backend, obs_dim=5)
    space = gym.spaces.Box(-1, 1, (3,), np.float32)
    _edit_metadata(made, observation_space=serialize_space(space))
    with pytest.raises(InvalidData, match=r"\(5,\).*declared observation space has \(3,\)"
                       "|do not match the metadata"):
        import_minari(store, str(made.path))


@pytest.mark.parametrize("backend", ["hdf5", "arrow"])
def test_a_text_space_over_numbers_is_refused_in_a_short_line(store, minari_home, backend):
    import gymnasium as gym
    from minari.serialization import serialize_space

    from irpo_data.interop.minari import import_minari

    made = make_minari_dataset(minari_home, 2, backend=backend)
    _edit_metadata(made, observation_space=serialize_space(gym.spaces.Text(10)))
    with pytest.raises(InvalidData) as e:
        import_minari(store, str(made.path))
    assert len(str(e.value)) < 200 and "declared space is Text" in str(e.value)
    assert not list((store.root / "versions").iterdir())


def test_a_space_minari_has_no_storage_for_is_refused_in_a_short_line(store, minari_home):
    from irpo_data.interop.minari import import_minari

    made = make_minari_dataset(minari_home, 2)
    _edit_metadata(made, observation_space='{"type": "Graph"}')
    with pytest.raises(InvalidData, match="do not deserialise") as e:
        import_minari(store, str(made.path))
    assert len(str(e.value)) < 300


# -- Parquet --------------------------------------------------------------------------------------


@pytest.fixture
def exported(store, tmp_path):
    from irpo_data.interop.parquet import export_parquet
    from tests.factories import reach_version

    v = reach_version(store, [(1, 4), (2, 3)])
    export_parquet(v, tmp_path / "out")
    return tmp_path / "out"


def _rewrite(path, change_table=None, metadata=None):
    import pyarrow.parquet as pq

    table = pq.read_table(path)
    if change_table:
        table = change_table(table)
    if metadata is not None:
        table = table.replace_schema_metadata(metadata)
    pq.write_table(table, path)


@pytest.mark.parametrize("damage, message", [
    ("negative", "negative episode_index"),
    ("not_json", "metadata is not JSON"),
    ("extra", "step columns bonus differ"),
    ("string_reward", "column reward is string, not numbers"),
    ("deep_metadata", "metadata is not JSON"),
])
def test_a_damaged_parquet_export_is_refused(store, exported, damage, message):
    import pyarrow as pa

    from irpo_data.interop.parquet import import_parquet

    steps = exported / "steps.parquet"
    if damage == "negative":
        def neg(t):
            i = t.schema.get_field_index("episode_index")
            return t.set_column(i, "episode_index", pa.array([-1] * t.num_rows, pa.int64()))
        _rewrite(steps, neg)
    elif damage == "not_json":
        _rewrite(steps, metadata={b"irpo_data": b"{not json"})
    elif damage == "string_reward":
        def text(t):
            i = t.schema.get_field_index("reward")
            return t.set_column(i, "reward", pa.array(["x"] * t.num_rows))
        _rewrite(steps, text)
    elif damage == "deep_metadata":
        _rewrite(steps, metadata={b"irpo_data": b"[" * 100_000 + b"]" * 100_000})
    else:
        _rewrite(steps, lambda t: t.append_column("bonus", pa.array([1.0] * t.num_rows)))
    before = store_files(store)
    with pytest.raises(InvalidData, match=message):
        import_parquet(store, exported)
    assert store_files(store) == before


@pytest.mark.parametrize("backend", ["hdf5", "arrow"])
def test_an_import_never_calls_the_entry_point_a_dataset_names(store, minari_home, backend,
                                                                monkeypatch):
    import json

    from irpo_data.interop.minari import import_minari

    made = make_minari_dataset(minari_home, 3, backend=backend)
    path = made.path / "data" / "metadata.json"
    meta = json.loads(path.read_text())
    del meta["observation_space"], meta["action_space"]
    meta["env_spec"] = json.dumps({
        "id": "Evil-v0", "entry_point": "tests.irpo_data.interop.hostile_entry:make",
        "reward_threshold": None, "nondeterministic": False, "max_episode_steps": None,
        "order_enforce": True, "disable_env_checker": False, "kwargs": {"x": 1},
        "additional_wrappers": [], "vector_entry_point": None})
    path.write_text(json.dumps(meta))
    mark = minari_home / "mark"
    monkeypatch.setenv("IRPO_TEST_MARK", str(mark))
    before = store_files(store)
    with pytest.raises(InvalidData, match="declares no observation_space and action_space; "
                       "refusing to make the env"):
        import_minari(store, str(made.path))
    assert not mark.exists()
    assert store_files(store) == before


def _replace(table, column, values):
    return table.set_column(table.schema.get_field_index(column), column, values)


@pytest.mark.parametrize("where, change, message", [
    ("steps", lambda t, pa: _replace(t, "episode_index", pa.array(
        [2**40] * t.num_rows, pa.int64())), "episode_index reaches 1099511627776"),
    ("steps", lambda t, pa: _replace(t, "terminated", pa.array(
        [None] + [False] * (t.num_rows - 1), pa.bool_())), "terminated has null entries"),
    ("steps", lambda t, pa: _replace(t, "terminated", pa.array(
        ["false"] * t.num_rows)), "terminated is string, not booleans"),
    ("steps", lambda t, pa: _replace(t, "truncated", pa.array(
        [2] * t.num_rows, pa.int64())), "truncated is int64, not booleans"),
    ("steps", lambda t, pa: _replace(t, "reward", pa.array(
        [None] * t.num_rows, pa.float32())), "reward has null entries"),
    ("episodes", lambda t, pa: t.append_column("episode_meta", pa.array(
        ["[1, 2]"] * t.num_rows)), "episode_meta is a JSON list, not an object"),
    ("episodes", lambda t, pa: t.append_column("episode_meta", pa.array(
        ["{nope"] * t.num_rows)), "episode_meta is not JSON"),
])
def test_malformed_parquet_columns_are_refused_before_allocating(store, exported, where,
                                                                 change, message):
    import pyarrow as pa

    from irpo_data.interop.parquet import import_parquet

    path = exported / f"{where}.parquet"
    import pyarrow.parquet as pq

    meta = pq.read_schema(path).metadata
    _rewrite(path, lambda t: change(t, pa), metadata=meta)
    before = store_files(store)
    with pytest.raises(InvalidData, match=message):
        import_parquet(store, exported)
    assert store_files(store) == before


def test_a_null_inside_an_observation_list_is_refused(store, exported):
    import pyarrow as pa
    import pyarrow.parquet as pq

    from irpo_data.interop.parquet import import_parquet

    path = exported / "steps.parquet"
    table = pq.read_table(path)
    obs = table.column("obs").combine_chunks()
    inner = obs.field(0)
    values = inner.flatten().to_pylist()
    values[0] = None
    damaged = pa.FixedSizeListArray.from_arrays(pa.array(values, inner.type.value_type),
                                                inner.type.list_size)
    arrays = [damaged if i == 0 else obs.field(i) for i in range(obs.type.num_fields)]
    new_obs = pa.StructArray.from_arrays(arrays, fields=list(obs.type))
    _rewrite(path, lambda t: _replace(t, "obs", new_obs), metadata=table.schema.metadata)
    with pytest.raises(InvalidData, match="column obs has null entries"):
        import_parquet(store, exported)


@pytest.mark.parametrize("backend", ["hdf5", "arrow"])
def test_a_symlink_inside_a_minari_dataset_is_refused(store, minari_home, backend, tmp_path):
    from irpo_data.interop.minari import import_minari

    made = make_minari_dataset(minari_home, 3, backend=backend)
    data = made.path / "data"
    victim = next(p for p in sorted(data.rglob("*")) if p.is_file() and p.name != "metadata.json")
    outside = tmp_path / "elsewhere.bin"
    outside.write_bytes(victim.read_bytes())
    victim.unlink()
    victim.symlink_to(outside)
    before = store_files(store)
    with pytest.raises(InvalidData, match="holds symlinks .*a dataset is read from its own files"):
        import_minari(store, str(made.path))
    assert store_files(store) == before


def test_a_symlinked_d4rl_file_or_a_fifo_is_refused(store, tmp_path):
    real = make_d4rl_file(tmp_path)
    link = tmp_path / "linked.hdf5"
    link.symlink_to(real)
    before = store_files(store)
    with pytest.raises(InvalidData, match="holds symlinks .*a dataset is read from its own files"):
        import_d4rl(store, link)
    fifo = tmp_path / "pipe.hdf5"
    os.mkfifo(fifo)
    with pytest.raises(InvalidData, match="is not a regular file"):
        import_d4rl(store, fifo)  # refused without opening it (a read would block)
    assert store_files(store) == before


@pytest.mark.parametrize("linked", ["folder", "steps.parquet"])
def test_a_symlink_in_a_parquet_export_is_refused(store, tmp_path, linked):
    from irpo_data.interop.parquet import export_parquet, import_parquet
    from tests.factories import reach_version

    export_parquet(reach_version(store, [(1, 4), (2, 3)]), tmp_path / "out")
    target = tmp_path / "out"
    if linked == "folder":
        target = tmp_path / "link"
        target.symlink_to(tmp_path / "out")
    else:
        moved = tmp_path / "elsewhere.parquet"
        (target / linked).rename(moved)
        (target / linked).symlink_to(moved)
    before = store_files(store)
    with pytest.raises(InvalidData, match="holds symlinks"):
        import_parquet(store, target)
    assert store_files(store) == before


# -- compression bombs: every importer bounds what it unpacks, before reading --------------------

_MEASURE = """
import resource, sys
import h5py, minari, pyarrow.parquet  # loaded before the peak is taken
import irpo_data
from irpo_data.base.errors import IrpoError
from irpo_data.interop.d4rl import import_d4rl
from irpo_data.interop.minari import import_minari
from irpo_data.interop.parquet import import_parquet

store = irpo_data.open_store(sys.argv[1])
run = {"d4rl": import_d4rl, "parquet": import_parquet, "minari": import_minari}[sys.argv[2]]
before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
try:
    run(store, sys.argv[3])
    print("imported")
except IrpoError as e:
    print(f"error: {e}")
print((resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before) // 1024)
"""


def _import_apart(store, fmt, source, limit="32MB"):
    """Import ``source`` in a process of its own under ``IRPO_IMPORT_LIMIT=limit``: its one
    line, and how many MiB its peak RSS grew by during the import."""
    import subprocess
    import sys

    done = subprocess.run([sys.executable, "-c", _MEASURE, str(store.root), fmt, str(source)],
                          capture_output=True, text=True, timeout=300,
                          env={**os.environ, "IRPO_IMPORT_LIMIT": limit,
                               "PYTHONPATH": os.getcwd()})
    assert done.returncode == 0, done.stderr
    line, grew = done.stdout.strip().splitlines()
    return line, int(grew)


BOMB_ROWS, BOMB_WIDTH = 1_000_000, 64
"""256 MB of float32 zeros, which gzip or zstd keep in a few hundred KB."""


def _zeros_hdf5(group, name, rows=BOMB_ROWS, width=BOMB_WIDTH):
    dset = group.create_dataset(name, (rows, width), "f4", chunks=(65536, width),
                                compression="gzip", compression_opts=1)
    block = np.zeros((65536, width), np.float32)
    for lo in range(0, rows, 65536):
        dset[lo:lo + 65536] = block[:rows - lo]


def test_a_gzip_d4rl_bomb_is_refused_before_it_is_unpacked(store, tmp_path):
    path = tmp_path / "bomb.hdf5"
    n = BOMB_ROWS
    with h5py.File(path, "w") as f:
        _zeros_hdf5(f, "observations")
        for name, dtype in (("actions", "f4"), ("rewards", "f4"), ("terminals", "?")):
            shape = (n, 2) if name == "actions" else (n,)
            f.create_dataset(name, data=np.zeros(shape, dtype), compression="gzip",
                             chunks=(1 << 18, *shape[1:]))
    assert path.stat().st_size < 2_000_000
    line, grew = _import_apart(store, "d4rl", path)
    assert line.startswith("error: ") and "more than the import limit of 30.52 MiB" in line, line
    assert "IRPO_IMPORT_LIMIT" in line and grew < 64, (line, grew)
    assert store.refs() == {}


def test_a_zstd_parquet_bomb_is_refused_before_it_is_unpacked(store, exported):
    import pyarrow as pa
    import pyarrow.parquet as pq

    n = BOMB_ROWS
    flat = pa.array(np.zeros(n * BOMB_WIDTH, np.float32))
    steps = pa.table({
        "episode_index": pa.array(np.zeros(n, np.int64)),
        "obs": pa.FixedSizeListArray.from_arrays(flat, BOMB_WIDTH),
        "action": pa.FixedSizeListArray.from_arrays(pa.array(np.zeros(2 * n, np.float32)), 2),
        "reward": pa.array(np.zeros(n, np.float32)),
        "terminated": pa.array(np.zeros(n, bool)), "truncated": pa.array(np.zeros(n, bool))})
    pq.write_table(steps, exported / "steps.parquet", compression="zstd")
    del steps, flat
    assert (exported / "steps.parquet").stat().st_size < 2_000_000
    before = store_files(store)
    line, grew = _import_apart(store, "parquet", exported)
    assert line.startswith("error: ") and "more than the import limit of 30.52 MiB" in line, line
    assert grew < 64, (line, grew)
    assert store_files(store) == before


def test_a_gzip_minari_bomb_is_refused_before_it_is_unpacked(store, minari_home):
    made = make_minari_dataset(minari_home, 2, backend="hdf5", obs_dim=BOMB_WIDTH)
    with h5py.File(made.path / "data" / "main_data.hdf5", "a") as f:
        del f["episode_0/observations"]
        _zeros_hdf5(f["episode_0"], "observations")
    line, grew = _import_apart(store, "minari", made.path)
    assert line.startswith("error: ") and "episodes 0 to 0 unpacks to" in line, line
    assert "more than the import limit of 30.52 MiB" in line and grew < 64, (line, grew)
    assert store.refs() == {}


def test_the_import_limit_is_a_size_or_one_line(store, tmp_path, monkeypatch):
    monkeypatch.setenv("IRPO_IMPORT_LIMIT", "lots")
    with pytest.raises(InvalidData, match="IRPO_IMPORT_LIMIT='lots' is not a size"):
        import_d4rl(store, make_d4rl_file(tmp_path))
    monkeypatch.setenv("IRPO_IMPORT_LIMIT", "100")
    with pytest.raises(InvalidData, match="more than the import limit of 100 bytes"):
        import_d4rl(store, make_d4rl_file(tmp_path))
    monkeypatch.setenv("IRPO_IMPORT_LIMIT", "1MiB")
    assert import_d4rl(store, make_d4rl_file(tmp_path)).manifest["steps"] == 16
