"""One repetition as a small, picklable job, and the warm environments a worker keeps between jobs.

A :class:`RepetitionJob` carries only what defines a repetition (the registered env id, the env's
keyword arguments, the weights, the seed); :func:`run_repetition_job` runs it in whatever process it
lands in, on that process's warm environment for the configuration (built by ``gym.make`` on first
use and kept: at most :data:`MAX_WARM_ENVS` configurations a process, least recently used closed
first; an env id and its keyword arguments are one configuration). The first build of a
configuration in a process that had to plan the reference or compile the NMPC (a cold disk cache on
that machine) logs a WARNING naming the worker.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import logging
import os
import socket
import sys
import threading
import time
from collections import OrderedDict
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from typing import Any, TypeVar

import numpy as np
from numpy.typing import ArrayLike

from winding_env import DEFAULT_ENV_ID

logger = logging.getLogger(__name__)

T = TypeVar("T")

#: Warm environments (configurations) a process keeps; the least recently used is closed first.
MAX_WARM_ENVS = 4

#: Loggers whose records during an env's construction mean that its disk cache was cold: the
#: planner cache logs only when it stores (or rejects) an entry, the code generator when it
#: compiles. Mapped to what the worker then reports.
_COLD_SIGNS = {
    "winding_env.planner.cache": "planned the reference",
    "winding_env.nmpc.codegen": "compiled the NMPC",
}


def _plain(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {"__dataclass__": type(value).__qualname__, **dataclasses.asdict(value)}
    raise TypeError(f"env_kwargs value of type {type(value).__name__} has no canonical JSON form")


def env_key(env_kwargs: Mapping[str, Any]) -> str:
    """Canonical JSON of ``env_kwargs`` (sorted keys; arrays as lists): one key per configuration.

    Raises:
        TypeError: If a value is not JSON-like (numbers, strings, sequences, arrays, dataclasses).
    """
    return json.dumps(dict(env_kwargs), sort_keys=True, separators=(",", ":"), default=_plain)


def check_env_id(env_id: str) -> str:
    """``env_id`` if it is a registered id of :data:`winding_env.ENV_VERSIONS`.

    Raises:
        ValueError: If it is not.
    """
    from winding_env import version_kwargs

    try:
        version_kwargs(env_id)  # the one check of an id
    except ValueError as exc:
        raise ValueError(f"env_id: {exc}") from exc
    return env_id


def warm_key(env_id: str, env_kwargs: Mapping[str, Any]) -> str:
    """The key of a configuration among a process's warm envs: :func:`env_key`, prefixed by a non-default id."""
    key = env_key(env_kwargs)
    return key if env_id == DEFAULT_ENV_ID else f"{env_id} {key}"


def _float_tuple(name: str, values: ArrayLike) -> tuple[float, ...]:
    arr = np.asarray(values, dtype=float).reshape(-1)
    if arr.size == 0:
        raise ValueError(f"{name} must hold at least one weight, got {values!r}")
    return tuple(float(x) for x in arr)


@dataclass(frozen=True)
class RepetitionJob:
    """One repetition: ``env.reset(seed=seed, options={"Q": q, "R": r[, "pose": pose]})`` on the configured env.

    Args:
        env_kwargs: Keyword arguments of ``gym.make(env_id, ...)`` (copied).
        q: diag(Q) (an array is converted to a tuple of floats; see also :meth:`from_weights`).
        r: diag(R), likewise.
        seed: Seed of the repetition. ``None`` leaves the env's random generator as it is: fine
            for the deterministic default task (``joint_noise_std=0``); give every job of a noisy
            task its own seed, or its result depends on what the worker ran before.
        trajectory: Keep ``info["trajectory"]`` and ``info["tracking_error"]`` in the result (large: off by
            default).
        env_id: The registered env (default ``TetraWinding-v0``; :data:`winding_env.ENV_VERSIONS`).
        pose: ``[w_axis, w_posture]`` of the pose-aware NMPC (``TetraWinding-v1``); None: the env's
            initial pose (v1: (0.1, 1.0)). An env without the pose weights refuses one when it runs.

    Raises:
        ValueError: If ``q`` or ``r`` is empty, ``pose`` is not two weights, ``seed`` is negative or
            ``env_id`` is not registered.
        TypeError: If ``env_kwargs`` has no canonical JSON form (see :func:`env_key`).
    """

    env_kwargs: dict[str, Any]
    q: tuple[float, ...]
    r: tuple[float, ...]
    seed: int | None = None
    trajectory: bool = False
    env_id: str = DEFAULT_ENV_ID
    pose: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "env_kwargs", dict(self.env_kwargs))
        env_key(self.env_kwargs)  # fails here, in the caller, rather than in a worker
        check_env_id(self.env_id)
        object.__setattr__(self, "q", _float_tuple("q", self.q))
        object.__setattr__(self, "r", _float_tuple("r", self.r))
        if self.pose is not None:
            pose = _float_tuple("pose", self.pose)
            if len(pose) != 2:
                raise ValueError(f"pose must be [w_axis, w_posture], got {self.pose!r}")
            object.__setattr__(self, "pose", pose)
        if self.seed is not None:
            if isinstance(self.seed, bool) or not isinstance(self.seed, int | np.integer) or self.seed < 0:
                raise ValueError(f"seed must be None or an integer >= 0, got {self.seed!r}")
            object.__setattr__(self, "seed", int(self.seed))
        object.__setattr__(self, "trajectory", bool(self.trajectory))

    @classmethod
    def from_weights(
        cls, env_kwargs: Mapping[str, Any], q: ArrayLike, r: ArrayLike, seed: int | None = None,
        trajectory: bool = False, *, env_id: str = DEFAULT_ENV_ID, pose: ArrayLike | None = None,
    ) -> RepetitionJob:
        """The job for weights given as arrays (or any sequence of numbers)."""
        return cls(dict(env_kwargs), _float_tuple("q", q), _float_tuple("r", r), seed, trajectory, env_id,
                   None if pose is None else _float_tuple("pose", pose))

    @classmethod
    def from_weights_dict(
        cls, env_kwargs: Mapping[str, Any], weights: Mapping[str, ArrayLike], seed: int | None = None,
        trajectory: bool = False, *, env_id: str = DEFAULT_ENV_ID,
    ) -> RepetitionJob:
        """The job for a weights dict ``{"Q", "R"[, "pose"]}`` (as in ``info["weights"]``).

        Raises:
            ValueError: If ``weights`` has keys other than ``Q``, ``R`` and ``pose``, or lacks Q or R.
        """
        extra = set(weights) - {"Q", "R", "pose"}
        if extra or not {"Q", "R"} <= set(weights):
            raise ValueError(f"a weights dict has the keys 'Q', 'R' and optionally 'pose', got {sorted(weights)}")
        return cls.from_weights(env_kwargs, weights["Q"], weights["R"], seed, trajectory, env_id=env_id,
                                pose=weights.get("pose"))

    @property
    def options(self) -> dict[str, Any]:
        """The ``reset`` options of the repetition."""
        options: dict[str, Any] = {"Q": np.array(self.q), "R": np.array(self.r)}
        if self.pose is not None:
            options["pose"] = np.array(self.pose)
        return options


@dataclass(frozen=True)
class RepetitionResult:
    """What a repetition returns.

    Attributes:
        obs: The observation (the normalised KPI error vector) as a list of floats.
        reward: The reward ``step`` gives for these weights: the sum of ``info["reward_terms"]``.
        info: The env's info, without ``"trajectory"`` unless the job asked for it.
        worker: Where it ran (``host/pid``, and the dask worker's address on a dask worker).
        timing: The NMPC's wall-time KPIs of the repetition (``env.unwrapped.last_timing``).
    """

    obs: list[float]
    reward: float
    info: dict[str, Any]
    worker: str = field(compare=False)
    timing: dict[str, float] = field(default_factory=dict, compare=False)


@dataclass
class _WarmEnv:
    lock: threading.Lock
    env: Any = None
    closed: bool = False


_ENVS: OrderedDict[str, _WarmEnv] = OrderedDict()
_ENVS_LOCK = threading.Lock()
_BUILD_LOCK = threading.Lock()  # one build at a time per process: the cold-cache spy changes logger levels


def worker_name() -> str:
    """``host/pid`` of this process, with the dask worker's address when it runs on one."""
    name = f"{socket.gethostname()}/{os.getpid()}"
    if sys.modules.get("distributed") is not None:  # imported (and not blocked) here
        try:
            from distributed import get_worker

            name += f" ({get_worker().address})"
        except ValueError:  # not inside a dask worker
            pass
    return name


class _Spy(logging.Filter):
    """Notes whether a logger emitted INFO or above; passes on only what its handlers would have seen."""

    def __init__(self, threshold: int) -> None:
        super().__init__()
        self.threshold = threshold
        self.seen = False

    def filter(self, record: logging.LogRecord) -> bool:
        self.seen = self.seen or record.levelno >= logging.INFO
        return record.levelno >= self.threshold


@contextlib.contextmanager
def _cold_cache_spy() -> Iterator[list[str]]:
    """Yield a list that ends up naming what the block built because a disk cache was cold."""
    built: list[str] = []
    spies = []
    for name in _COLD_SIGNS:
        log = logging.getLogger(name)
        spy = _Spy(log.getEffectiveLevel())
        spies.append((log, log.level, spy))
        log.addFilter(spy)
        if spy.threshold > logging.INFO:
            log.setLevel(logging.INFO)
    try:
        yield built
    finally:
        for log, level, spy in spies:
            log.removeFilter(spy)
            log.setLevel(level)
            if spy.seen:
                built.append(_COLD_SIGNS[log.name])


def _build_env(env_id: str, env_kwargs: dict[str, Any], key: str) -> Any:
    import gymnasium as gym

    import winding_env  # noqa: F401  (registers the ids)

    with _BUILD_LOCK:
        start = time.perf_counter()
        with _cold_cache_spy() as built:
            env = gym.make(env_id, **env_kwargs)
        elapsed = time.perf_counter() - start
    if built:
        logger.warning("worker %s: cold disk cache for configuration %s: %s in %.1f s",
                       worker_name(), key, " and ".join(built), elapsed)
    else:
        logger.info("worker %s: built the env for configuration %s in %.2f s", worker_name(), key, elapsed)
    return env


def _entry(key: str) -> _WarmEnv:
    evicted: list[_WarmEnv] = []
    with _ENVS_LOCK:
        warm = _ENVS.get(key)
        if warm is None:
            warm = _ENVS[key] = _WarmEnv(lock=threading.Lock())
            while len(_ENVS) > MAX_WARM_ENVS:
                evicted.append(_ENVS.popitem(last=False)[1])
        _ENVS.move_to_end(key)
    for old in evicted:
        _close(old)
    return warm


def _close(warm: _WarmEnv) -> None:
    with warm.lock:
        warm.closed = True
        if warm.env is not None:
            warm.env.close()
            warm.env = None


def with_warm_env(env_kwargs: dict[str, Any], use: Callable[[Any], T], env_id: str = DEFAULT_ENV_ID) -> T:
    """``use(env)`` on this process's env for ``(env_id, env_kwargs)``, built on first use, held by one thread.

    For jobs bigger than one repetition (a whole tuning episode): ``use`` must start from
    ``env.reset(seed=...)``, which makes the env's state a function of that seed alone.

    Raises:
        ValueError: If ``env_id`` is not registered.
    """
    key = warm_key(check_env_id(env_id), env_kwargs)
    while True:
        warm = _entry(key)
        with warm.lock:
            if warm.closed:  # evicted or cleared between _entry and here: take the new entry
                continue
            if warm.env is None:
                warm.env = _build_env(env_id, env_kwargs, key)
            return use(warm.env)


def clear_env_cache() -> None:
    """Close this process's warm environments (the serial executor does it on shutdown)."""
    with _ENVS_LOCK:
        entries = list(_ENVS.values())
        _ENVS.clear()
    for warm in entries:
        _close(warm)


def warm_env_count() -> int:
    """How many environments this process keeps warm (built and not closed)."""
    with _ENVS_LOCK:
        return sum(1 for warm in _ENVS.values() if warm.env is not None)


def run_repetition_job(job: RepetitionJob) -> RepetitionResult:
    """Run ``job`` on this process's warm env for its configuration (picklable: send it to workers).

    The repetition depends only on ``(job.env_id, job.env_kwargs, job.q, job.r, job.pose, job.seed)``:
    ``reset`` restarts the controller's warm start, the QP solver and the servo, so the result is the
    same whichever worker runs it and whatever it ran before.
    """
    options = job.options

    def run(env: Any) -> tuple[Any, dict[str, Any], dict[str, float]]:
        obs, info = env.reset(seed=job.seed, options=options)
        return obs, info, dict(getattr(env.unwrapped, "last_timing", {}))

    obs, info, timing = with_warm_env(job.env_kwargs, run, env_id=job.env_id)
    if not job.trajectory:
        info = {k: v for k, v in info.items() if k not in ("trajectory", "tracking_error")}
    reward = float(sum(info["reward_terms"].values()))
    return RepetitionResult(obs=np.asarray(obs).tolist(), reward=reward, info=info, worker=worker_name(),
                            timing=timing)
