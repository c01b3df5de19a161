"""Checkpoints of an RL training run, so that a killed run continues where its last checkpoint left it.

A :class:`CheckpointStore` keeps, under ``<directory>/rl_checkpoints/``:

* one complete checkpoint directory (the last one), named in ``LATEST`` (replaced atomically:
  a kill while a checkpoint is written leaves the previous one in place), holding

  - ``model.zip``: the SB3 model (``model.save``: network weights, optimiser states, the entropy
    coefficient, SB3's counters ``num_timesteps``, ``_n_updates``, ``_episode_num`` and its
    last observation);
  - ``replay_buffer.pkl``: the replay buffer (off-policy algorithms; ``save_replay_buffer``);
  - ``evaluations.json``: every training evaluation recorded up to the checkpoint;
  - ``state.json``: the run's fingerprint, the counters, the random-number states (python,
    numpy's global generator that samples the replay buffer, torch, the action space that draws
    the warm-up actions) and the env's :meth:`snapshot` (its generator, the episode's schedule
    and counters);

* ``evaluations.jsonl``: every training evaluation, appended as it completes: what a killed run
  did after its last checkpoint. A resumed run runs those evaluations again and compares each
  one with its logged twin (:attr:`CheckpointStore.rerun`).

Checkpoints are taken between two SB3 steps (after the step's transition is stored and its
gradient steps are done), so the state above is everything the continuation depends on.
A store refuses a checkpoint whose fingerprint (algorithm settings, seeds, budget, env) differs
from the run's (:class:`CheckpointMismatch`).
"""

from __future__ import annotations

import json
import logging
import os
import random
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from agents.base import Evaluation
from agents.runs.log import first_difference

logger = logging.getLogger(__name__)

#: Version of the checkpoint format.
FORMAT = 1
#: Sub-directory of a run directory that holds the checkpoints.
SUBDIR = "rl_checkpoints"


class CheckpointMismatch(ValueError):
    """The run directory holds a checkpoint of another configuration (or one that must not be overwritten)."""


def _canonical(data: Any) -> Any:
    return json.loads(json.dumps(data, sort_keys=True, default=repr))


def _fsync_file(path: Path) -> None:
    with path.open("rb") as fh:
        os.fsync(fh.fileno())


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def capture_rng(model: Any) -> dict[str, Any]:
    """The random-number states an SB3 training step draws from, JSON-ready."""
    import torch

    # SB3 samples its replay buffer from numpy's legacy global generator: its state must be kept
    name, keys, pos, has_gauss, cached = np.random.get_state()  # type: ignore[misc]  # noqa: NPY002
    version, internal, gauss = random.getstate()
    return {
        "python": [version, list(internal), gauss],
        "numpy": [name, np.asarray(keys).tolist(), int(pos), int(has_gauss), float(cached)],
        "torch": torch.get_rng_state().tolist(),
        "action_space": model.action_space.np_random.bit_generator.state,
    }


def restore_rng(model: Any, state: dict[str, Any]) -> None:
    """Inverse of :func:`capture_rng`."""
    import torch

    version, internal, gauss = state["python"]
    random.setstate((version, tuple(internal), gauss))
    name, keys, pos, has_gauss, cached = state["numpy"]
    np.random.set_state((name, np.asarray(keys, dtype=np.uint32), pos, has_gauss, cached))  # noqa: NPY002
    torch.set_rng_state(torch.tensor(state["torch"], dtype=torch.uint8))
    model.action_space.np_random.bit_generator.state = state["action_space"]


@dataclass
class Checkpoint:
    """A checkpoint read back: its directory, ``state.json`` and the evaluations up to it."""

    path: Path
    state: dict[str, Any]
    evaluations: list[Evaluation] = field(default_factory=list)

    @property
    def finished(self) -> bool:
        """True for the checkpoint written when training ended (holds the result, continues nothing)."""
        return bool(self.state.get("finished"))


class CheckpointStore:
    """The checkpoints of one training run in a run directory (see the module docstring).

    Args:
        directory: The run directory (checkpoints go to ``directory/rl_checkpoints``).
        fingerprint: Everything that must be equal for a checkpoint to be continued (JSON-ready).
    """

    def __init__(self, directory: str | Path, fingerprint: dict[str, Any]) -> None:
        self.root = Path(directory) / SUBDIR
        self.fingerprint = _canonical(fingerprint)
        self.progress = self.root / "evaluations.jsonl"
        self._pending: list[dict[str, Any]] = []
        #: After a resume: evaluations of the killed run past its checkpoint, run again
        #: (``logged``), and how many came out identical (KPIs, e, weights; wall-clock figures aside).
        self.rerun: dict[str, int] = {"logged": 0, "compared": 0, "identical": 0}

    # ------------------------------------------------------------------ reading
    def latest(self) -> Path | None:
        """The directory of the last complete checkpoint, or None."""
        pointer = self.root / "LATEST"
        if not pointer.is_file():
            return None
        path = self.root / pointer.read_text().strip()
        return path if (path / "state.json").is_file() else None

    def read(self) -> Checkpoint | None:
        """The last checkpoint, or None; raises :class:`CheckpointMismatch` if it is another run's."""
        path = self.latest()
        if path is None:
            return None
        state = json.loads((path / "state.json").read_text())
        if state.get("format") != FORMAT:
            raise CheckpointMismatch(f"{path} is a checkpoint of another format ({state.get('format')}, "
                                     f"this code reads {FORMAT}): write this run to another directory")
        diff = first_difference(state.get("fingerprint"), self.fingerprint, "in the checkpoint")
        if diff is not None:
            raise CheckpointMismatch(
                f"{self.root} holds the checkpoint of a run with another configuration ({diff}); resume it with "
                "the same settings, or write this run to another directory"
            )
        evs = [Evaluation.from_dict(d) for d in json.loads((path / "evaluations.json").read_text())]
        return Checkpoint(path, state, evs)

    def open(self, resume: bool, overwrite: bool = False) -> Checkpoint | None:
        """The checkpoint a run starts from (None: start afresh), following the rules of :meth:`RLTuner.learn`.

        Args:
            resume: Continue from the last checkpoint (None if there is none: start afresh).
            overwrite: Not resuming, an earlier run's checkpoints are moved aside (to
                ``rl_checkpoints.<UTC time>``) instead of refused.

        Raises:
            CheckpointMismatch: On another configuration's checkpoint (resume), or on an earlier
                run's checkpoint when neither resuming nor overwriting.
        """
        if not resume:
            path = self.latest()
            if path is not None or self.progress.is_file():
                if not overwrite:
                    what = "an interrupted training run" if path is None else self._describe(path)
                    raise CheckpointMismatch(f"{self.root} holds the checkpoints of {what}: resume it, or move it "
                                             "aside, or write this run to another directory")
                aside = self.root.with_name(f"{SUBDIR}.{time.strftime('%Y%m%dT%H%M%SZ', time.gmtime())}")
                os.replace(self.root, aside)
                logger.warning("moved the earlier run's checkpoints to %s", aside)
            self._start_progress([])
            return None
        ckpt = self.read()
        logged = self._read_progress()
        done = ckpt.evaluations if ckpt is not None else []
        self._pending = logged[len(done):]
        self.rerun["logged"] = len(self._pending)
        if ckpt is None or not ckpt.finished:
            self._start_progress(done)
        return ckpt

    @staticmethod
    def _describe(path: Path) -> str:
        state = json.loads((path / "state.json").read_text())
        kind = "a finished" if state.get("finished") else "an unfinished"
        return f"{kind} training run (step {state.get('timesteps')}, {state.get('n_evaluations')} evaluations)"

    # ------------------------------------------------------------------ the progress log
    def _read_progress(self) -> list[dict[str, Any]]:
        if not self.progress.is_file():
            return []
        out = []
        for line in self.progress.read_bytes().split(b"\n"):
            try:
                out.append(json.loads(line))
            except json.JSONDecodeError:  # the empty tail, or a line a kill cut short
                continue
        return out

    def _start_progress(self, evaluations: list[Evaluation]) -> None:
        self.root.mkdir(parents=True, exist_ok=True)
        tmp = self.progress.with_suffix(".jsonl.tmp")
        with tmp.open("w") as fh:
            for ev in evaluations:
                fh.write(json.dumps(ev.to_dict(), allow_nan=True) + "\n")
        os.replace(tmp, self.progress)

    def append(self, ev: Evaluation) -> None:
        """Log one training evaluation (flushed); after a resume, compare it with its logged twin."""
        with self.progress.open("a") as fh:
            fh.write(json.dumps(ev.to_dict(), allow_nan=True) + "\n")
        if self._pending:
            twin = Evaluation.from_dict(self._pending.pop(0))
            self.rerun["compared"] += 1
            if twin.without_timing() == ev.without_timing():
                self.rerun["identical"] += 1
            else:
                logger.warning("evaluation %d run again after the resume differs from the killed run's", ev.index)

    # ------------------------------------------------------------------ writing
    def write(self, model: Any, evaluations: list[Evaluation], state: dict[str, Any], finished: bool = False) -> Path:
        """Write a checkpoint of ``model`` and make it the latest; removes the previous one.

        Args:
            model: The SB3 model, between two steps.
            evaluations: Every training evaluation so far.
            state: The run's counters, random-number states, env snapshot, ... (JSON-ready).
            finished: Training has ended (``state`` then holds the training result; no replay buffer).
        """
        self.root.mkdir(parents=True, exist_ok=True)
        previous = self.latest()
        seq = 1 + (int(previous.name.split("-")[0]) if previous is not None else 0)
        name = f"{seq:05d}-{'final' if finished else 'step'}-{int(model.num_timesteps):07d}"
        tmp = self.root / f".{name}.tmp"
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir()
        model.save(tmp / "model.zip")
        files = [tmp / "model.zip"]
        if not finished and getattr(model, "replay_buffer", None) is not None:
            model.save_replay_buffer(tmp / "replay_buffer.pkl")
            files.append(tmp / "replay_buffer.pkl")
        (tmp / "evaluations.json").write_text(json.dumps([ev.to_dict() for ev in evaluations], allow_nan=True))
        full = {"format": FORMAT, "fingerprint": self.fingerprint, "finished": finished, **state}
        (tmp / "state.json").write_text(json.dumps(full, allow_nan=True))
        files += [tmp / "evaluations.json", tmp / "state.json"]
        for f in files:
            _fsync_file(f)
        final = self.root / name
        os.replace(tmp, final)
        pointer = self.root / "LATEST.tmp"
        pointer.write_text(name + "\n")
        _fsync_file(pointer)
        os.replace(pointer, self.root / "LATEST")
        _fsync_dir(self.root)
        for other in self.root.iterdir():
            if other.is_dir() and other.name != name:
                shutil.rmtree(other, ignore_errors=True)
        logger.info("checkpoint %s (%d evaluations)", final, len(evaluations))
        return final


def restore_model(ckpt: Checkpoint, algo_class: Any, vec_env: Any, device: str) -> Any:
    """The SB3 model of ``ckpt`` on ``vec_env``, with its replay buffer and random-number states.

    ``force_reset=False`` keeps the saved last observation, so that training goes on from the
    step it stopped at instead of resetting the env (the env itself is restored from its snapshot
    by the caller).
    """
    model = algo_class.load(str(ckpt.path / "model.zip"), env=vec_env, device=device, force_reset=False)
    buffer = ckpt.path / "replay_buffer.pkl"
    if buffer.is_file():
        model.load_replay_buffer(str(buffer))
    if "rng" in ckpt.state:
        restore_rng(model, ckpt.state["rng"])
    return model


def peek(directory: str | Path) -> dict[str, Any] | None:
    """What the last checkpoint in a run directory holds, without checking its configuration (for messages).

    Returns:
        None if there is none, else ``{"path", "timesteps", "n_evaluations", "finished", "logged"}``
        (``logged``: evaluations in the progress log, the killed run's past the checkpoint included).
    """
    store = CheckpointStore(directory, {})
    path = store.latest()
    if path is None:
        return None
    state = json.loads((path / "state.json").read_text())
    return {"path": str(path), "timesteps": state.get("timesteps"), "n_evaluations": state.get("n_evaluations"),
            "finished": bool(state.get("finished")), "logged": len(store._read_progress())}
