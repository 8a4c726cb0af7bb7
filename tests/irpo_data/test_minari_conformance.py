"""Conformance with Minari: every space Minari writes, in both of its formats, imports into the
store and exports back whole.

Each case is a small dummy environment (its observation and action spaces, the infos it
reports, the seeds and options of its resets) written by ``minari.create_dataset_from_buffers``
in hdf5 or arrow, then imported, exported in the same format and compared with the original as
``minari.load_dataset`` reads both: every array with its dtype, the flags, the spaces, the
dataset and episode metadata (the reward statistics Minari's data collector writes included),
the env the dataset recovers, and ``minari.combine_datasets`` of the original with its export
against the original combined with itself.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import minari
import numpy as np
import pytest
from gymnasium import spaces
from minari import cli as minari_cli
from minari.data_collector.episode_buffer import EpisodeBuffer
from typer.testing import CliRunner

from irpo_data.base.errors import InvalidData
from irpo_data.interop.minari import export_minari, import_minari

FORMATS = ("hdf5", "arrow")
STATS = ("rewards_sum", "rewards_mean", "rewards_std", "rewards_max", "rewards_min")
IGNORED = ("dataset_id", "dataset_size", "combined_datasets")
UNICODE = "".join(chr(c) for c in range(0x20, 0x2FF)) + "者示序袋費欠走立🐝🗓🈸🐿🍯🚆▶️🎧🎇💫"


def box(low: float, high: float, shape: tuple[int, ...] | None = None,
        dtype: Any = np.float32) -> spaces.Box:
    return spaces.Box(low=low, high=high, shape=shape, dtype=dtype)


def image(*shape: int) -> spaces.Box:
    return spaces.Box(0, 255, shape, np.uint8)


# -- infos as Minari's data collector hands them over: T + 1 rows, the reset's first -----------


def timestep_info(t: int, rng: np.random.Generator) -> dict[str, Any]:
    return {"timestep": [np.array([i]) for i in range(t + 1)]}


def nested_info(t: int, rng: np.random.Generator) -> dict[str, Any]:
    return {"timestep": [np.array([i]) for i in range(t + 1)],
            "component_1": {"next_timestep": [np.array([i + 1]) for i in range(t + 1)]}}


def tuple_env_info(t: int, rng: np.random.Generator) -> dict[str, Any]:
    return {"info_1": [np.ones((2, 2)) for _ in range(t + 1)],
            "component_1": {"component_1_info_1": [np.ones((2,)) for _ in range(t + 1)]},
            "pair": ([np.full(3, i, np.int32) for i in range(t + 1)],
                     [float(i) / 2 for i in range(t + 1)])}


def typed_info(t: int, rng: np.random.Generator) -> dict[str, Any]:
    """One info of each dtype and shape a step reports: arrays of float32, int8 and bool,
    Python floats, ints, bools and strings (one per step) and a goal reached flag."""
    return {"pos": [rng.normal(size=(2, 3)).astype(np.float32) for _ in range(t + 1)],
            "phase": [["reach", "grasp", "lift ✓"][i % 3] for i in range(t + 1)],
            "count": [rng.integers(-5, 5, (4,)).astype(np.int8) for _ in range(t + 1)],
            "contact": [rng.integers(0, 2, (2,)).astype(bool) for _ in range(t + 1)],
            "distance": [float(d) for d in rng.normal(size=t + 1)],
            "steps_left": [int(t - i) for i in range(t + 1)],
            "is_success": [False] * t + [True]}


# -- the environments ---------------------------------------------------------------------------


@dataclass(frozen=True)
class Env:
    """A dummy environment: its spaces, the infos its episodes report, how its datasets are
    made (``jpeg`` encodes image spaces; ``stats`` writes the reward statistics of Minari's data
    collector into each episode's metadata), and the formats Minari itself can write it in."""

    name: str
    observation_space: spaces.Space
    action_space: spaces.Space
    infos: Callable[[int, np.random.Generator], dict[str, Any]] | None = None
    lengths: tuple[int, ...] = (3, 5, 2)
    jpeg: bool = True
    stats: bool = False
    reward_dtype: str = "float64"
    formats: tuple[str, ...] = FORMATS
    gym_id: str | None = None
    """A Gymnasium env whose spaces and spec the dataset has, in place of a dummy env's."""

    @classmethod
    def of_gym(cls, name: str, gym_id: str, module: str | None = None, **kwargs: Any) -> Env:
        """The case of a real env, its spaces read from the env itself (None if ``module``,
        which registers it, or its simulator is not installed)."""
        import importlib.util

        if module and importlib.util.find_spec(module) is None:
            return None
        if module:
            __import__(module)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            env = gym.make(gym_id)
        env.close()
        return cls(name, env.observation_space, env.action_space, gym_id=gym_id, **kwargs)


NESTED = spaces.Dict({"component_1": box(-1, 1),
                      "component_2": spaces.Dict({"subcomponent_1": box(2, 3),
                                                  "subcomponent_2": box(4, 5)})})
TUPLE_OF_TUPLE = spaces.Tuple((box(2, 3), spaces.Tuple((box(2, 3), box(4, 5)))))
COMBO = spaces.Tuple((box(2, 3), spaces.Tuple((
    box(2, 3),
    spaces.Dict({"component_1": box(-1, 1),
                 "component_2": spaces.Dict({
                     "subcomponent_1": box(2, 3),
                     "subcomponent_2": spaces.Tuple((box(4, 5), spaces.Discrete(10)))}),
                 "component_3": spaces.Text(30, min_length=5)})))))

ENVS = [
    Env("box", box(-1, 4, (3,)), box(-1, 4, (2,)), timestep_info, stats=True),
    Env("single-step", box(-1, 4, (3,)), box(-1, 4, (2,)), timestep_info, lengths=(1, 1)),
    Env("multi-dim-box", box(-1, 4, (3, 3, 3)), box(-1, 4, (2, 2, 2))),
    Env("box-dtypes", box(-100, 100, (2, 3), np.int16), box(-1, 1, (4,), np.float64),
        typed_info, stats=True, reward_dtype="float32"),
    Env("box-uint8-small", box(0, 255, (8, 8), np.uint8), box(0, 10, (1,), np.int32),
        reward_dtype="int64"),
    Env("discrete", spaces.Discrete(10, start=2), spaces.Discrete(3), timestep_info,
        stats=True),
    Env("multi-space", spaces.MultiDiscrete([10, 2, 4], dtype=np.int32), spaces.MultiBinary(10),
        timestep_info),
    Env("multi-2d", spaces.MultiBinary([2, 3]), spaces.MultiDiscrete([[2, 3], [4, 5]])),
    Env("text", spaces.Text(20, charset=UNICODE), spaces.Text(10, min_length=2, charset="01")),
    Env("dict", NESTED, NESTED, nested_info, stats=True),
    Env("tuple", TUPLE_OF_TUPLE, spaces.Tuple((box(2, 3), box(4, 5))), tuple_env_info),
    Env("tuple-discrete-box", spaces.Tuple((box(-1, 4), spaces.Discrete(5))),
        spaces.Tuple((spaces.Discrete(1), spaces.Discrete(5))), timestep_info),
    Env("combo", COMBO, spaces.Tuple((box(2, 3), box(4, 5)))),
    Env("dict-text-action", box(-1, 1, (2,)),
        spaces.Dict({"say": spaces.Text(8), "move": spaces.Discrete(4)})),
    Env("image-rgb", image(32, 32, 3), spaces.Discrete(4), timestep_info, stats=True),
    Env("image-gray-dict", spaces.Dict({"camera": image(40, 32), "state": box(-1, 1, (2,))}),
        box(-1, 1, (2,)), nested_info),
    Env("image-raw", image(32, 32, 3), box(-1, 1, (2,)), jpeg=False),
    Env("image-action", box(-1, 1, (2,)), image(32, 32), formats=("hdf5",)),
    Env.of_gym("cartpole", "CartPole-v1", infos=timestep_info, stats=True),
    Env.of_gym("pendulum", "Pendulum-v1", reward_dtype="float32"),
    Env.of_gym("hopper", "Hopper-v5", "mujoco", infos=typed_info),
    Env.of_gym("panda-reach", "PandaReach-v3", "panda_gym", infos=typed_info, stats=True),
]
ENVS = [env for env in ENVS if env is not None]
BY_NAME = {env.name: env for env in ENVS}
CASES = [pytest.param(env.name, fmt, id=f"{env.name}-{fmt}")
         for env in ENVS for fmt in FORMATS if fmt in env.formats]


class ConformanceEnv(gym.Env):
    """The env a case's dataset names in its env spec, so that ``recover_environment`` works."""

    def __init__(self, case: str):
        env = BY_NAME[case]
        self.observation_space, self.action_space = env.observation_space, env.action_space

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.observation_space.seed(seed)
        return self.observation_space.sample(), {}

    def step(self, action):
        return self.observation_space.sample(), 0.0, False, False, {}


def env_spec(env: Env) -> gym.envs.registration.EnvSpec:
    if env.gym_id:
        return gym.spec(env.gym_id)
    return gym.envs.registration.EnvSpec(
        id=f"irpo-conformance/{env.name}-v0", entry_point=f"{__name__}:ConformanceEnv",
        kwargs={"case": env.name}, max_episode_steps=10)


# -- making the original -------------------------------------------------------------------------


def stack(space: spaces.Space, samples: list[Any]) -> Any:
    """T samples of ``space`` as one episode's data: arrays of T rows, nested as the space."""
    if isinstance(space, spaces.Dict):
        return {k: stack(sub, [s[k] for s in samples]) for k, sub in space.spaces.items()}
    if isinstance(space, spaces.Tuple):
        return tuple(stack(sub, [s[i] for s in samples]) for i, sub in enumerate(space.spaces))
    if isinstance(space, spaces.Text):
        return list(samples)
    return np.stack([np.asarray(s, dtype=space.dtype) for s in samples])


def buffers(env: Env, seed: int = 0) -> list[EpisodeBuffer]:
    rng = np.random.default_rng(seed)
    env.observation_space.seed(seed)
    env.action_space.seed(seed + 1)
    out = []
    for i, t in enumerate(env.lengths):
        term = np.zeros(t, bool)
        term[-1] = i % 2 == 0
        rewards = rng.normal(size=t) * 3 if env.reward_dtype != "int64" else rng.integers(-3, 4, t)
        out.append(EpisodeBuffer(
            seed=[42, None, 7][i % 3],
            options=[None, {"max_timesteps": 5, "mode": {"level": 2}}, None][i % 3],
            observations=stack(env.observation_space,
                               [env.observation_space.sample() for _ in range(t + 1)]),
            actions=stack(env.action_space, [env.action_space.sample() for _ in range(t)]),
            rewards=rewards.astype(env.reward_dtype),
            terminations=term, truncations=~term & (np.arange(t) == t - 1),
            infos=env.infos(t, rng) if env.infos else None))
    return out


def reward_stats(rewards: np.ndarray) -> dict[str, float]:
    """The statistics Minari's data collector writes into each episode's metadata."""
    r = np.asarray(rewards)
    return {"rewards_sum": float(r.sum()), "rewards_mean": float(r.mean()),
            "rewards_std": float(r.std()), "rewards_max": float(r.max()),
            "rewards_min": float(r.min())}


def make_original(env: Env, fmt: str) -> str:
    dataset_id = f"conformance/{env.name}-{fmt}-v0"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ds = minari.create_dataset_from_buffers(
            dataset_id, buffers(env), env=env_spec(env), algorithm_name="random",
            author="tests", author_email="tests@example.org",
            code_permalink="https://example.org/conformance", description=f"{env.name} dummy",
            data_format=fmt, requirements=["gymnasium"], jpeg_encoding=env.jpeg,
            **SCORES if env.stats else {})
        if env.stats:  # as Minari's DataCollector does after writing each episode
            eps = list(ds.iterate_episodes())
            ds.storage.update_episode_metadata([reward_stats(ep.rewards) for ep in eps],
                                               [ep.id for ep in eps])
    return dataset_id


SCORES = {"ref_min_score": -12.5, "ref_max_score": 30.0, "num_episodes_average_score": 5}
"""Reference scores (given, so that Minari runs no policy to find them)."""


def load(dataset_id: str) -> minari.MinariDataset:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return minari.load_dataset(dataset_id)


# -- comparing -----------------------------------------------------------------------------------


def assert_same(a: Any, b: Any, where: str, ordered: bool = True) -> None:
    """The same tree of values: dict keys (in order, if ``ordered``), tuples, lists, and arrays
    of the same dtype, shape and values (object arrays element by element)."""
    if isinstance(a, dict):
        keys_a, keys_b = (list(a), list(b)) if ordered else (sorted(a), sorted(b))
        assert isinstance(b, dict) and keys_a == keys_b, f"{where}: keys {keys_a} != {keys_b}"
        for k in a:
            assert_same(a[k], b[k], f"{where}/{k}", ordered)
    elif isinstance(a, tuple | list):
        assert type(a) is type(b) and len(a) == len(b), f"{where}: {a!r} != {b!r}"
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            assert_same(x, y, f"{where}[{i}]", ordered)
    elif isinstance(a, np.ndarray):
        assert isinstance(b, np.ndarray), f"{where}: {type(b).__name__}, not an array"
        assert (a.dtype, a.shape) == (b.dtype, b.shape), \
            f"{where}: {a.dtype}{a.shape} != {b.dtype}{b.shape}"
        if a.dtype == object:
            for i, (x, y) in enumerate(zip(a.reshape(-1), b.reshape(-1), strict=True)):
                assert_same(x, y, f"{where}[{i}]", ordered)
        else:
            assert a.tobytes() == b.tobytes(), f"{where}: values differ"
    else:
        assert type(a) is type(b) and a == b, f"{where}: {a!r} != {b!r}"


def episodes_of(ds: minari.MinariDataset) -> tuple[list | None, str | None]:
    """Every episode of ``ds``, or the error Minari raises reading them."""
    try:
        return list(ds.iterate_episodes()), None
    except Exception as e:  # noqa: BLE001 - compared with what the original gives
        return None, f"{type(e).__name__}: {e}"


STEP_FIELDS = ("observations", "actions", "rewards", "terminations", "truncations")


def assert_same_episodes(original: minari.MinariDataset, other: minari.MinariDataset,
                         fields: tuple[str, ...] = (*STEP_FIELDS, "infos")) -> None:
    """Every episode the same, bit for bit (the keys of infos in any order: the store keeps
    one column per info, by name), or the same error where Minari cannot read the first."""
    (a, error_a), (b, error_b) = episodes_of(original), episodes_of(other)
    assert error_b == error_a
    if a is None:
        return
    assert len(a) == len(b)
    for ep_a, ep_b in zip(a, b, strict=True):
        for field in fields:
            assert_same(getattr(ep_a, field), getattr(ep_b, field), f"episode {ep_a.id} {field}",
                        ordered=field != "infos")


def metadata(ds: minari.MinariDataset) -> dict[str, Any]:
    return {k: v for k, v in ds.storage.metadata.items() if k not in IGNORED}


def at(data: Any, i: int) -> Any:
    """Step ``i`` of one episode's (nested) observations or actions."""
    if isinstance(data, dict):
        return {k: at(v, i) for k, v in data.items()}
    if isinstance(data, tuple):
        return tuple(at(v, i) for v in data)
    return data[i]


def assert_integrity(ds: minari.MinariDataset) -> None:
    """What Minari's own helpers check of a dataset: every observation and action in its space,
    as many rewards and flags as actions, and the totals of the metadata."""
    episodes = list(ds.iterate_episodes())
    assert len(episodes) == ds.total_episodes
    for ep in episodes:
        t = len(ep)
        assert len(ep.rewards) == len(ep.terminations) == len(ep.truncations) == t
        for i in range(t + 1):
            assert ds.observation_space.contains(at(ep.observations, i)), (ep.id, i)
        for i in range(t):
            assert ds.action_space.contains(at(ep.actions, i)), (ep.id, i)
    assert sum(len(ep) for ep in episodes) == ds.total_steps


def combined(datasets: list[minari.MinariDataset], dataset_id: str):
    """``minari.combine_datasets`` and what it gives back: the dataset, or the error that
    Minari raised."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            return minari.combine_datasets(datasets, dataset_id), None
        except Exception as e:  # noqa: BLE001 - compared with what the original gives
            return None, f"{type(e).__name__}: {e}".replace(dataset_id, "<id>")


# -- the suite -----------------------------------------------------------------------------------


@pytest.fixture
def minari_root(tmp_path: Path, monkeypatch) -> Path:
    root = tmp_path / "minari"
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    return root


@pytest.mark.parametrize(("case", "fmt"), CASES)
def test_round_trip(store, minari_root, case: str, fmt: str) -> None:
    env = BY_NAME[case]
    source_id = make_original(env, fmt)
    original = load(source_id)
    assert_integrity(original)  # the dummy env's dataset is one Minari itself reads whole

    version = import_minari(store, source_id)
    assert len(version) == len(env.lengths)
    assert int(version.manifest["steps"]) == sum(env.lengths)
    queried = store.sql(f'SELECT t, obs, action FROM "{version.name}".steps')
    assert queried.num_rows == sum(env.lengths)  # every space is a column DuckDB reads
    back_id = f"back/nested/namespace/{case}-{fmt}-v0"  # namespaces nest, as Minari's may
    export_minari(version, back_id, backend=fmt)
    back = load(back_id)

    assert back.storage.metadata["data_format"] == fmt
    assert_integrity(back)
    assert back.observation_space == original.observation_space
    assert back.action_space == original.action_space
    assert_same_episodes(original, back)
    assert metadata(back) == metadata(original)
    for eval_env in (False, True):
        recovered = back.recover_environment(eval_env=eval_env)
        assert recovered.spec == original.recover_environment(eval_env=eval_env).spec
        assert recovered.observation_space == back.observation_space
        assert recovered.action_space == back.action_space
    if env.stats:
        returns = np.array([-3.0, 0.0, 12.5])
        assert np.array_equal(minari.get_normalized_score(back, returns),
                              minari.get_normalized_score(original, returns))
    shown = CliRunner().invoke(minari_cli.app, ["show", back_id])
    assert shown.exit_code == 0 and f"{env.name} dummy" in shown.output, shown.output

    ids = range(original.total_episodes)
    for ep, meta_a, meta_b in zip(original.iterate_episodes(),
                                  original.storage.get_episode_metadata(ids),
                                  back.storage.get_episode_metadata(ids), strict=True):
        assert {k: v for k, v in meta_b.items() if k not in STATS} == \
            {k: v for k, v in meta_a.items() if k not in STATS}, ep.id
        assert {k: meta_b[k] for k in STATS} == reward_stats(ep.rewards), ep.id
        if env.stats:
            assert {k: meta_b[k] for k in STATS} == {k: meta_a[k] for k in STATS}, ep.id

    # where Minari cannot combine the original with itself, or read what it combined, the
    # export fails alike
    twice, twice_error = combined([original, original], f"both-{case}-{fmt}-v0")
    mixed, mixed_error = combined([original, back], f"both-{case}-{fmt}-v1")
    assert mixed_error == twice_error
    if twice is not None:
        assert_same_episodes(twice, mixed)
        assert metadata(mixed) == metadata(twice)

    # the other backend holds the same steps (Minari's backends decode infos each their way)
    other = next(f for f in FORMATS if f != fmt)
    if other in env.formats:
        export_minari(version, f"other/{case}-{fmt}-v0", backend=other)
        crossed = load(f"other/{case}-{fmt}-v0")
        assert crossed.observation_space == original.observation_space
        assert crossed.action_space == original.action_space
        assert_same_episodes(original, crossed, STEP_FIELDS)
    else:
        with pytest.raises(InvalidData, match=f"export this version with backend {fmt}"):
            export_minari(version, f"other/{case}-{fmt}-v0", backend=other)

    assert back_id in minari.list_local_datasets()
    minari.delete_dataset(back_id)
    assert back_id not in minari.list_local_datasets()


def test_every_space_of_minari_has_a_case() -> None:
    """The cases cover every space Minari stores, as observations and as actions."""
    def kinds(space: spaces.Space) -> set[str]:
        if isinstance(space, spaces.Dict | spaces.Tuple):
            subs = space.spaces.values() if isinstance(space, spaces.Dict) else space.spaces
            return {type(space).__name__}.union(*(kinds(s) for s in subs))
        from minari.dataset.minari_storage import is_image_space

        return {"image" if is_image_space(space) else type(space).__name__}

    wanted = {"Box", "image", "Discrete", "MultiDiscrete", "MultiBinary", "Text", "Dict", "Tuple"}
    assert set().union(*(kinds(e.observation_space) for e in ENVS)) == wanted
    assert set().union(*(kinds(e.action_space) for e in ENVS)) == wanted
