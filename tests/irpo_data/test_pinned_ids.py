"""Property: for any sequence of imports, boosts, tags and gcs, every id ever printed resolves to
itself and reads back the same arrays."""

import tempfile
from pathlib import Path

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import irpo_data
from irpo_data.base.errors import IrpoError
from tests.factories import reach_version

CELLS = st.lists(st.tuples(st.integers(0, 5), st.integers(1, 6)), min_size=1, max_size=4)
OPS = st.lists(
    st.one_of(
        st.tuples(st.just("import"), CELLS, st.integers(0, 3)),
        st.tuples(st.just("boost"), st.integers(0, 20), st.integers(0, 20)),
        st.tuples(st.just("tag"), st.integers(0, 20), st.sampled_from(["best", "Best", "x1"])),
        st.tuples(st.just("gc"), st.booleans()),
    ),
    min_size=1, max_size=10,
)


def _read(store, ref):
    v = store.get(ref)
    return v.to_numpy(["obs", "action", "reward"]), v.episodes().column("episode_uid").to_pylist()


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(OPS)
def test_every_printed_id_reads_the_same_bytes_forever(ops):
    with tempfile.TemporaryDirectory() as tmp:
        store = irpo_data.init_store(Path(tmp) / "store")
        printed: dict[str, tuple] = {}
        for op in ops:
            try:
                if op[0] == "import":
                    v = reach_version(store, op[1], seed=op[2])
                elif op[0] == "boost":
                    ids = list(printed)
                    if not ids:
                        continue
                    v = store.boost(ids[op[1] % len(ids)], ids[op[2] % len(ids)])
                elif op[0] == "tag":
                    ids = list(printed)
                    if not ids:
                        continue
                    v = store.tag(ids[op[1] % len(ids)], op[2])
                else:
                    store.gc(drop_cache=op[1])
                    v = None
            except IrpoError:
                continue  # a refused name, say: nothing may change
            if v is not None:
                printed.setdefault(v.id, _read(store, v.id))
            for vid, (arrays, uids) in printed.items():
                assert store.resolve(vid) == vid
                got, got_uids = _read(store, vid)
                assert got_uids == uids
                for k in arrays:
                    np.testing.assert_array_equal(got[k], arrays[k])
        assert store.verify().ok
