"""The robust law's offline model: a sweep of the nominal plant over x = log10(Q/R), computed once per task.

:class:`NominalSweep` holds the KPI errors of one repetition of the nominal plant at each x of a grid
(:data:`SWEEP_GRID`, tied weights ``Q = 10^(x/2) I3``, ``R = 10^(-x/2) I6``; on ``TetraWinding-v1`` the pose
weights held at the law's start pose). It is the robust law's sensitivity: the secant of the sweep between two
settings, ``S = (e_sweep(x1) - e_sweep(x0)) / (x1 - x0)``, costs no part. :func:`nominal_sweep` runs it on
seeds disjoint from the benchmark's held-out ones (:data:`SWEEP_SEED`) and caches it like the plans: under the
cache root of :mod:`winding_env.cache_paths` (``ilc_sweep/``), keyed by the task (the env id, its keyword
arguments with the scenario set to ``nominal``, the pose, the grid and the seed), written atomically under a
lock (two processes that need the same sweep run it once) and validated on load (an entry that does not parse,
names another key or holds non-finite errors is run again, with a warning). Its repetitions are offline: the
tuner reports them (``summary()["n_offline_repetitions"]``), whether this process ran them, found them cached or
loaded them from the package (``summary()["sweep_source"]``).

**Shipped sweeps.** The package carries the sweeps of the demo's two tasks (``make demo``: ``TetraWinding-v0``
and ``-v1`` with ``layers=4, edges=None``, v1's pose held at its initial one) in :data:`SHIPPED_DIR`
(``agents/ilc/shipped/``, package data), written by ``scripts/demo.py [--env ...] --ship-sweep
agents/ilc/shipped`` (:func:`ship`: the sweep run afresh, no cache read). It is a read-only second cache
directory behind the user's: :func:`nominal_sweep` looks there when the user's directory has no valid entry of
the key, validates a shipped entry exactly like a cached one (it parses, names this key and version, holds
finite errors) and never writes to it; a bad shipped entry is logged as a warning and the sweep is run (and
cached in the user's directory) as if nothing were shipped. ``tests/test_ilc_sweep.py`` runs settings of each
shipped sweep again and compares them with it (the slow tier: every setting).
"""

from __future__ import annotations

import hashlib
import json
import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from winding_env.cache_paths import atomic_write, cache_root, exclusive_lock, jsonable, usable_dir

FloatArray = NDArray[np.float64]
logger = logging.getLogger(__name__)

#: x = log10(Q/R) of the sweep: from identity (0) past the stability limit of the default task (4.5 on v0).
#: Settings beyond its end are modelled by its last one: the loop is chaotic there on the default task.
SWEEP_GRID: tuple[float, ...] = tuple(round(0.25 * i, 2) for i in range(25))

#: The seed of the sweep's repetitions: disjoint from the held-out seeds, as the benchmark's offline work
#: (:data:`agents.benchmark.protocol.OFFLINE_SEED`).
SWEEP_SEED = 1000

#: Bumped when what a sweep measures changes (old cache entries are then ignored).
SWEEP_VERSION = 1

#: Read-only directory of the sweeps shipped with the package (see the module docstring).
SHIPPED_DIR = Path(__file__).with_name("shipped")

#: Where a sweep came from (:attr:`NominalSweep.source`).
SOURCES = ("given", "run", "cache", "shipped")

#: The keyword arguments that do not change the nominal plant's repetition at given weights.
_NOT_THE_TASK = ("scenario", "presets", "episode_length", "terminate_on_targets", "wall_clock_kpis", "initial_q",
                 "initial_r", "reward_weights")


@dataclass(frozen=True)
class NominalSweep:
    """KPI errors of the nominal plant over x = log10(Q/R) (see the module docstring).

    Attributes:
        xs: The settings, ascending.
        errors: The error vector ``e`` at each setting (4 components on v0, 6 on v1).
        met: Whether each repetition met every target.
        aborted: Whether each repetition was aborted.
        pose: The pose weights ``[w_axis, w_posture]`` held (v1), or None (v0).
        key: The cache key of the task (empty for a sweep made by hand).
        computed: The repetitions this process ran for it (0: loaded from the cache, or given).
        source: Where it came from: ``"run"`` (here), ``"cache"`` (the user's), ``"shipped"`` (the package's,
            :data:`SHIPPED_DIR`) or ``"given"`` (made by hand).
    """

    xs: tuple[float, ...]
    errors: tuple[tuple[float, ...], ...]
    met: tuple[bool, ...]
    aborted: tuple[bool, ...]
    pose: tuple[float, ...] | None = None
    key: str = ""
    computed: int = 0
    source: str = "given"

    def __post_init__(self) -> None:
        """Validate the sweep.

        Raises:
            ValueError: Fewer than two settings, settings not ascending or not finite, error vectors of
                different lengths or non-finite, or flags of another length.
        """
        xs = np.asarray(self.xs, dtype=np.float64)
        if xs.ndim != 1 or xs.size < 2 or not np.all(np.isfinite(xs)) or np.any(np.diff(xs) <= 0):
            raise ValueError(f"a sweep needs two or more finite ascending settings, got {self.xs!r}")
        e = np.asarray(self.errors, dtype=np.float64) if len({len(v) for v in self.errors}) == 1 else None
        if e is None or e.shape[0] != xs.size or e.ndim != 2 or not np.all(np.isfinite(e)):
            raise ValueError("a sweep needs one finite error vector of the same length per setting")
        if len(self.met) != xs.size or len(self.aborted) != xs.size:
            raise ValueError("a sweep needs one met and one aborted flag per setting")
        if self.source not in SOURCES:
            raise ValueError(f"a sweep's source is one of {SOURCES}, got {self.source!r}")

    @property
    def repetitions(self) -> int:
        """What the sweep cost in repetitions of the nominal plant (offline), wherever it was run."""
        return len(self.xs)

    def model(self, x: float) -> FloatArray:
        """The sweep's error vector at ``x``: linear between its settings, its end values beyond them."""
        xs = np.asarray(self.xs, dtype=np.float64)
        e = np.asarray(self.errors, dtype=np.float64)
        return np.array([np.interp(float(x), xs, e[:, i]) for i in range(e.shape[1])])

    def secant(self, x0: float, x1: float) -> FloatArray:
        """``S = (model(x1) - model(x0)) / (x1 - x0)`` as an ``(n_e, 1)`` matrix; the local slope when they meet."""
        if abs(x1 - x0) < 1e-9:
            h = 0.5 * float(np.min(np.diff(np.asarray(self.xs, dtype=np.float64))))
            x0, x1 = x0 - h, x0 + h
        return ((self.model(x1) - self.model(x0)) / (x1 - x0)).reshape(-1, 1)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready (the cache entry's body)."""
        return {"version": SWEEP_VERSION, "key": self.key, "xs": list(self.xs),
                "errors": [list(v) for v in self.errors], "met": list(self.met), "aborted": list(self.aborted),
                "pose": None if self.pose is None else list(self.pose)}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> NominalSweep:
        """The sweep of :meth:`to_dict`.

        Raises:
            ValueError: If it is not one (the checks of the class).
        """
        try:
            pose = data.get("pose")
            return cls(xs=tuple(float(x) for x in data["xs"]),
                       errors=tuple(tuple(float(v) for v in row) for row in data["errors"]),
                       met=tuple(bool(m) for m in data["met"]), aborted=tuple(bool(a) for a in data["aborted"]),
                       pose=None if pose is None else tuple(float(p) for p in pose), key=str(data.get("key", "")))
        except (KeyError, TypeError) as exc:
            raise ValueError(f"not a nominal sweep: {exc}") from exc


def sweep_key(env_id: str, env_kwargs: Mapping[str, Any], pose: Sequence[float] | None,
              grid: Sequence[float] = SWEEP_GRID, seed: int = SWEEP_SEED) -> str:
    """The cache key of a task's sweep: a hash of what its repetitions depend on."""
    task = {k: v for k, v in sorted(env_kwargs.items()) if k not in _NOT_THE_TASK}
    doc = {"version": SWEEP_VERSION, "env_id": env_id, "task": jsonable(task), "seed": seed,
           "pose": None if pose is None else [float(p) for p in pose], "grid": [float(x) for x in grid]}
    text = json.dumps(doc, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:40]


def sweep_dir() -> Path:
    """The sweep cache directory (created; a fallback if the root cannot be written)."""
    return usable_dir(cache_root() / "ilc_sweep")


def entry_name(key: str) -> str:
    """The file name of the entry of ``key`` (in the user's cache and in :data:`SHIPPED_DIR`)."""
    return f"sweep-{key}.json"


def _load(path: Path, key: str, source: str = "cache") -> NominalSweep | None:
    if not path.is_file():
        return None
    try:
        data = json.loads(path.read_text())
        sweep = NominalSweep.from_dict(data)
        if data.get("version") != SWEEP_VERSION or sweep.key != key:
            raise ValueError("another key or version")
        return replace(sweep, source=source)
    except (OSError, ValueError) as exc:
        what = "shipped nominal sweep" if source == "shipped" else "nominal sweep cache entry"
        logger.warning("%s %s is unusable (%s): running the sweep again", what, path, exc)
        return None


def shipped_keys(shipped_dir: Path | None = None) -> frozenset[str]:
    """Keys of the sweeps in ``shipped_dir`` (default :data:`SHIPPED_DIR`; :func:`nominal_sweep` still validates
    them)."""
    directory = SHIPPED_DIR if shipped_dir is None else shipped_dir
    if not directory.is_dir():
        return frozenset()
    return frozenset(path.stem.removeprefix("sweep-") for path in directory.glob("sweep-*.json"))


def env_task(env: Any) -> tuple[str, dict[str, Any]]:
    """The registered id and ``gym.make`` keyword arguments of a made env (``env.spec``).

    Raises:
        ValueError: If the env was not made by ``gym.make`` of a registered id (no spec to rebuild it from).
    """
    spec = getattr(env, "spec", None) or getattr(getattr(env, "unwrapped", env), "spec", None)
    env_id = getattr(spec, "id", None)
    if not isinstance(env_id, str):
        raise ValueError("the robust ILC law sweeps the nominal plant of the env's task, and this env has no "
                         "registered spec to build it from: make the env with gym.make, give the tuner a sweep "
                         "(ILCTuner(sweep=...)), or use the paper's law (ILCConfig(law='paper'))")
    return env_id, dict(getattr(spec, "kwargs", None) or {})


def nominal_sweep(env_id: str, env_kwargs: Mapping[str, Any], pose: Sequence[float] | None,
                  grid: Sequence[float] = SWEEP_GRID, seed: int = SWEEP_SEED, cache: bool = True,
                  shipped: bool = True) -> NominalSweep:
    """The sweep of the nominal plant of the task ``(env_id, env_kwargs)``: from the cache, else the package's
    shipped one, else run and cached.

    Args:
        env_id: The registered env.
        env_kwargs: Its ``gym.make`` keyword arguments (the scenario is set to ``nominal``).
        pose: The pose weights to hold (v1), or None (v0).
        grid: The settings x.
        seed: The seed of every repetition.
        cache: Read and write the cache (False: always run; nothing shipped is read either).
        shipped: Also read the sweeps shipped with the package (:data:`SHIPPED_DIR`, behind the cache).

    Returns:
        The sweep; ``computed`` the repetitions run here (0 when loaded), ``source`` where it came from.
    """
    key = sweep_key(env_id, env_kwargs, pose, grid, seed)
    kwargs: dict[str, Any] = {k: v for k, v in env_kwargs.items() if k not in _NOT_THE_TASK} | {"scenario": "nominal"}
    path = sweep_dir() / entry_name(key)

    def run(env: Any) -> NominalSweep:
        errors, met, aborted = [], [], []
        for x in grid:
            w: dict[str, Any] = {"Q": [10.0 ** (x / 2)] * 3, "R": [10.0 ** (-x / 2)] * 6}
            if pose is not None:
                w["pose"] = [float(p) for p in pose]
            obs, info = env.reset(seed=seed, options=w)
            errors.append(tuple(float(v) for v in np.asarray(obs, dtype=np.float64)))
            met.append(bool(info["targets_met"]))
            aborted.append(bool(info.get("aborted")))
            logger.info("nominal sweep x = %g: e = %s", x, np.round(errors[-1], 3))
        return NominalSweep(tuple(float(x) for x in grid), tuple(errors), tuple(met), tuple(aborted),
                            None if pose is None else tuple(float(p) for p in pose), key, computed=len(grid),
                            source="run")

    def on_own_env() -> NominalSweep:
        # an env of its own, closed after: never a worker's warm env, which a caller may be holding
        import gymnasium as gym

        import winding_env  # noqa: F401  (registers the ids)

        env = gym.make(env_id, **kwargs)
        try:
            return run(env)
        finally:
            env.close()

    if not cache:
        return on_own_env()
    with exclusive_lock(path.with_suffix(".lock")):
        found = _load(path, key)
        if found is None and shipped and SHIPPED_DIR.resolve() != path.parent.resolve():
            found = _load(SHIPPED_DIR / entry_name(key), key, source="shipped")
            if found is not None:
                logger.info("nominal sweep of %s loaded from the shipped sweeps (%s)", env_id, key[:12])
        if found is not None:
            return found
        logger.info("running the nominal sweep of %s (%d repetitions, offline) into %s", env_id, len(grid), path)
        sweep = on_own_env()
        atomic_write(path, json.dumps(sweep.to_dict(), indent=1).encode())
        return sweep


def ship(directory: Path, env_id: str, env_kwargs: Mapping[str, Any], pose: Sequence[float] | None) -> NominalSweep:
    """Run the sweep of a task afresh (no cache, nothing shipped read) and write it into ``directory`` as an entry
    :func:`nominal_sweep` reads (the package's are in :data:`SHIPPED_DIR`).

    Returns:
        The sweep written.
    """
    sweep = nominal_sweep(env_id, env_kwargs, pose, cache=False)
    directory.mkdir(parents=True, exist_ok=True)
    atomic_write(directory / entry_name(sweep.key), json.dumps(sweep.to_dict(), indent=1).encode())
    logger.info("shipped the nominal sweep of %s (%s) into %s", env_id, sweep.key[:12], directory)
    return sweep
