"""Argument types shared by the scripts: a nonsense value is an argparse error (exit status 2) before anything runs.

Each factory returns a ``type=`` callable for ``ArgumentParser.add_argument``; its error message (shown by
argparse as ``argument --flag: ...``) gives the accepted range. Ranges of the env's own keyword arguments come
from the env (:data:`winding_env.conditions.LIMITS`, :mod:`winding_env.envs.weights`), and :func:`check_env`
runs the env's validation of a whole combination of flags (e.g. ``--edges`` against ``--layers``) without
building anything.
"""

from __future__ import annotations

import argparse
import json
import math
import re
from collections.abc import Callable, Collection, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

if TYPE_CHECKING:
    from winding_env.scenarios import Scenario

#: Largest seed the scripts accept (numpy and Gymnasium take any non-negative integer; 2^32 - 1 is the
#: largest that every seeding API in the stack, torch's included, takes as it is).
MAX_SEED = 2**32 - 1

T = TypeVar("T")


def _interval(lo: float, hi: float, lo_open: bool, hi_open: bool) -> str:
    def g(x: float) -> str:
        return "inf" if math.isinf(x) else f"{x:g}"

    return f"{'(' if lo_open else '['}{g(lo)}, {g(hi)}{')' if hi_open else ']'}"


def int_in(lo: int, hi: int) -> Callable[[str], int]:
    """An integer in ``[lo, hi]``."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be an integer in [{lo}, {hi}], got {text!r}") from None
        if not lo <= value <= hi:
            raise argparse.ArgumentTypeError(f"must be an integer in [{lo}, {hi}], got {value}")
        return value

    parse.__name__ = f"integer in [{lo}, {hi}]"
    return parse


def float_in(lo: float, hi: float, *, lo_open: bool = False, hi_open: bool = False,
             unit: str = "") -> Callable[[str], float]:
    """A finite number in ``[lo, hi]`` (ends excluded with ``lo_open``/``hi_open``; ``hi`` may be inf)."""
    where = _interval(lo, hi, lo_open, hi_open) + (f" {unit}" if unit else "")

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be a finite number in {where}, got {text!r}") from None
        inside = (lo < value if lo_open else lo <= value) and (value < hi if hi_open else value <= hi)
        if not (math.isfinite(value) and inside):
            raise argparse.ArgumentTypeError(f"must be a finite number in {where}, got {text!r}")
        return value

    parse.__name__ = f"number in {where}"
    return parse


#: A seed: an integer in [0, MAX_SEED].
seed = int_in(0, MAX_SEED)


def seed_items(lo: int = 0, hi: int = MAX_SEED) -> Callable[[str], list[int]]:
    """One item of a seed list, the one syntax of every script's seed flags: ``"7"``, ``"0-4"`` or ``"0,2,5"``.

    Used with ``nargs="+"`` (``--seeds 0-4 7``); :func:`flatten` joins the items, keeping their order.
    """

    def parse(text: str) -> list[int]:
        seeds: list[int] = []
        for part in text.split(","):
            first, sep, last = part.strip().partition("-")
            try:
                seeds += list(range(int(first), int(last) + 1)) if sep else [int(first)]
            except ValueError:
                raise argparse.ArgumentTypeError(
                    f"a seed list is integers and ranges 'a-b', e.g. '0-4 7' or '0,2,5'; got {text!r}") from None
            if sep and int(last) < int(first):
                raise argparse.ArgumentTypeError(f"empty seed range {part!r} (write it low-high)")
        bad = [s for s in seeds if not lo <= s <= hi]
        if bad:
            raise argparse.ArgumentTypeError(f"seeds must be integers in [{lo}, {hi}], got {bad[0]} in {text!r}")
        return seeds

    parse.__name__ = "seed list"
    return parse


def flatten(items: Sequence[Sequence[T]]) -> list[T]:
    """The values of a ``nargs`` list of items (:func:`seed_items`, :func:`name_items`), in order, each once."""
    return list(dict.fromkeys(s for item in items for s in item))


def name_items(known: Collection[str] | None = None, what: str = "name") -> Callable[[str], list[str]]:
    """One item of a list of names, the syntax of every list flag (as of the seed lists): ``"wear"`` or
    ``"wear,shift"``; used with ``nargs`` (``--scenarios wear shift``), :func:`flatten` joins the items.

    Args:
        known: The accepted names (None: any non-empty name).
        what: What a name is, for the error message.
    """

    def parse(text: str) -> list[str]:
        names = [part.strip() for part in text.split(",")]
        if not all(names):
            raise argparse.ArgumentTypeError(f"a list of {what}s is names separated by spaces or commas, "
                                             f"got {text!r}")
        bad = [n for n in names if known is not None and n not in known]
        if bad:
            raise argparse.ArgumentTypeError(f"unknown {what} {bad[0]!r}; one of: {', '.join(known or ())}")
        return names

    parse.__name__ = f"{what} list"
    return parse
#: Finite numbers > 0 and >= 0.
positive = float_in(0.0, math.inf, lo_open=True)
non_negative = float_in(0.0, math.inf)


def existing_file(suffixes: Sequence[str] = ()) -> Callable[[str], Path]:
    """The path of an existing file (with one of ``suffixes``, if given)."""

    def parse(text: str) -> Path:
        path = Path(text)
        if suffixes and path.suffix not in suffixes:
            raise argparse.ArgumentTypeError(f"must be a {' or '.join(suffixes)} file, got {text!r}")
        if not path.is_file():
            raise argparse.ArgumentTypeError(f"must be an existing file, got {text!r} (not found)")
        return path

    parse.__name__ = "existing file"
    return parse


def output_file(suffixes: Sequence[str], parent_exists: bool = True) -> Callable[[str], Path]:
    """A file to write: one of ``suffixes``, not a directory, in an existing directory (``parent_exists``) or in
    one that can be created (no part of its path is a file)."""

    def parse(text: str) -> Path:
        path = Path(text)
        if path.suffix not in suffixes:
            raise argparse.ArgumentTypeError(f"must name a {' or '.join(suffixes)} file, got {text!r}")
        if path.is_dir():
            raise argparse.ArgumentTypeError(f"must be a file, got the directory {text!r}")
        if parent_exists and not path.parent.is_dir():
            raise argparse.ArgumentTypeError(f"must be a file in an existing directory, got {text!r}")
        if any(p.exists() and not p.is_dir() for p in path.parents):
            raise argparse.ArgumentTypeError(f"must be a file in a directory, got {text!r} (a parent is a file)")
        return path

    parse.__name__ = "output file"
    return parse


def output_dir(text: str) -> Path:
    """A directory to write into (created if missing): not an existing file."""
    path = Path(text)
    if path.exists() and not path.is_dir():
        raise argparse.ArgumentTypeError(f"must be a directory (it is created if missing), got the file {text!r}")
    return path


#: Env flags: the ranges of the env's own keyword arguments.
layers = int_in(1, 20)
edges = int_in(1, 8 * 20)

#: The env id of every command when ``--env`` is not given: the paper's task.
DEFAULT_ENV = "TetraWinding-v0"


def add_env_argument(parser: argparse.ArgumentParser | Any, default: str = DEFAULT_ENV) -> None:
    """Add ``--env ID``: one of the registered ids of :data:`winding_env.ENV_VERSIONS` (an unknown id: exit 2).

    ``parser`` may be an argument group.
    """
    from winding_env import ENV_VERSIONS

    parser.add_argument("--env", choices=sorted(ENV_VERSIONS), default=default, metavar="ID", dest="env_id",
                        help=f"the registered env: {' or '.join(sorted(ENV_VERSIONS))} (default {default}; "
                             "v1 is the winding-complete task: pose-aware NMPC, 11 weights, tilt and clearance "
                             "in the targets)")


def check_env(parser: argparse.ArgumentParser, flags: dict[str, tuple[str, Any]],
              env_id: str = DEFAULT_ENV) -> None:
    """Validate a combination of env flags as the env would, without building it.

    Args:
        parser: Whose ``error`` reports a rejected combination (exit status 2).
        flags: ``{"--flag": (env keyword, value)}``; values that are None are left to the env's default.
        env_id: The registered env the flags configure (its version's keywords come first, as in ``gym.make``).

    """
    from winding_env import version_kwargs
    from winding_env.envs.config import config_from_kwargs

    kwargs = {name: value for name, value in flags.values() if value is not None}
    try:
        config_from_kwargs(**{**version_kwargs(env_id), **kwargs})
    except ValueError as exc:
        named = [flag for flag, (name, _) in flags.items() if name in str(exc)] or list(flags)
        parser.error(f"argument {'/'.join(named)}: {exc}")


def weight_setting(text: str) -> tuple[float, float]:
    """``"Q,R"``: one diag(Q) and one diag(R) value, within the bounds of the action space."""
    from winding_env.envs.weights import Q_BOUNDS, R_BOUNDS

    try:
        q, r = (float(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"a setting is 'Q,R', e.g. 100,0.01; got {text!r}") from None
    if not (math.isfinite(q) and Q_BOUNDS[0] <= q <= Q_BOUNDS[1] and math.isfinite(r)
            and R_BOUNDS[0] <= r <= R_BOUNDS[1]):
        raise argparse.ArgumentTypeError(f"a setting 'Q,R' needs Q in [{Q_BOUNDS[0]:g}, {Q_BOUNDS[1]:g}] and R in "
                                         f"[{R_BOUNDS[0]:g}, {R_BOUNDS[1]:g}], got {text!r}")
    return q, r


def run_dir(text: str) -> Path:
    """An existing directory holding a run to resume."""
    path = Path(text).expanduser()
    if not path.is_dir():
        raise argparse.ArgumentTypeError(f"no run directory {text!r} (give the --out of the run to resume)")
    return path


def repetition_bar(total: int | None, desc: str, postfix: Callable[[Any], dict[str, str]]) -> tuple[Any, Any]:
    """A tqdm bar over a tuner's repetitions: ``(callback, close)`` for the run loop; ``postfix(ev)`` labels each."""
    from tqdm import tqdm

    bar = tqdm(total=total, desc=desc, unit="rep", dynamic_ncols=True)

    def cb(ev: Any, info: dict[str, Any]) -> bool:
        bar.update(1)
        bar.set_postfix(**postfix(ev))
        return True

    return cb, bar.close


#: A file scenario's name: it names the scenario in tables, in ``benchmark_<name>.png`` and in the episodes' logs.
SCENARIO_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]*")


def scenario_file(text: str) -> tuple[str, Scenario]:
    """``(path, scenario)`` of a scenario JSON file (the format of ``Scenario.from_dict``), read and validated.

    The file must give the scenario a ``"name"`` (letters, digits, ``_``, ``-``, ``.``): its name in tables and
    files. Every error names the file.
    """
    from winding_env.scenarios import Scenario

    try:
        data = json.loads(Path(text).read_text())
    except OSError as exc:
        raise argparse.ArgumentTypeError(f"{text}: cannot read it ({exc.strerror or exc})") from None
    except ValueError as exc:  # bad JSON, or not text
        raise argparse.ArgumentTypeError(f"{text}: not a JSON file ({exc})") from None
    if not isinstance(data, dict) or "name" not in data:
        raise argparse.ArgumentTypeError(f"{text}: a scenario file is a JSON object with a \"name\" (its name in "
                                         "tables and files)")
    try:
        scenario = Scenario.from_dict(data)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"{text}: {exc}") from None
    if not SCENARIO_NAME.fullmatch(scenario.name):
        raise argparse.ArgumentTypeError(f"{text}: the name {scenario.name!r} must be letters, digits, '_', '-' and "
                                         "'.' (it names files), starting with a letter or digit")
    return text, scenario


def add_scenario_file_argument(parser: argparse.ArgumentParser | Any, help: str) -> None:
    """Add ``--scenario-file FILE [FILE ...]`` (repeatable): :func:`scenario_file` each, into ``args.scenario_files``.

    ``parser`` may be an argument group.
    """
    parser.add_argument("--scenario-file", nargs="+", action="extend", type=scenario_file, default=[],
                        metavar="FILE", dest="scenario_files", help=help)


def file_scenarios(parser: argparse.ArgumentParser, files: Sequence[tuple[str, Scenario]], seeds: Sequence[int],
                   episode_length: int | None = None) -> list[Scenario]:
    """The scenarios of ``--scenario-file``, checked: a parser error names the file whose scenario takes a preset's
    name or another file's, or whose schedule fails on one of ``seeds`` (``episode_length`` steps after the
    reset; None: the file's own)."""
    from agents.benchmark.calibration import check_schedule
    from winding_env.scenarios import PRESETS

    seen: dict[str, str] = {}
    for path, scenario in files:
        if scenario.name in PRESETS:
            parser.error(f"argument --scenario-file: {path}: the name {scenario.name!r} is a preset's; give the "
                         "file's scenario another \"name\"")
        if scenario.name in seen:
            parser.error(f"argument --scenario-file: {seen[scenario.name]} and {path} both name their scenario "
                         f"{scenario.name!r}")
        seen[scenario.name] = path
        try:
            check_schedule(scenario, seeds, scenario.episode_length if episode_length is None else episode_length)
        except ValueError as exc:
            parser.error(f"argument --scenario-file: {path}: {exc}")
    return [scenario for _, scenario in files]
