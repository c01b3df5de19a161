"""The env's episode state as a JSON-ready snapshot, for resuming a run (``reset(options={"snapshot": s})``)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from winding_env.conditions import Conditions

#: Version of the snapshot format.
SNAPSHOT_VERSION = 1


@dataclass(frozen=True)
class EpisodeState:
    """What the env knows about its episode after a repetition (no simulator state: every repetition starts at rest).

    Attributes:
        np_random: The generator's ``bit_generator.state``.
        np_random_seed: The seed the generator was made from (Gymnasium's ``np_random_seed``).
        repetition: Repetitions run in the episode.
        steps: ``step`` calls since ``reset``.
        product: The schedule name of the current product.
        schedule: ``(conditions, product)`` per repetition.
        abrupt: Whether an abrupt change takes effect at each repetition.
        obs: The last observation.
    """

    np_random: Mapping[str, Any]
    np_random_seed: Any
    repetition: int
    steps: int
    product: str
    schedule: list[tuple[Conditions, str]]
    abrupt: list[bool]
    obs: NDArray[np.float32]

    def encode(self) -> dict[str, Any]:
        """The state as a JSON-ready dict."""
        return {
            "version": SNAPSHOT_VERSION,
            "np_random": self.np_random,
            "np_random_seed": self.np_random_seed,
            "repetition": self.repetition,
            "steps": self.steps,
            "product": self.product,
            "schedule": [[c.to_dict(), p] for c, p in self.schedule],
            "abrupt": list(self.abrupt),
            "obs": [float(x) for x in self.obs],
        }


def decode(snap: Any, products: set[str], obs_shape: tuple[int, ...]) -> EpisodeState:
    """A snapshot taken by :meth:`EpisodeState.encode`, checked against the restoring env's products and observation.

    Raises:
        ValueError: If it is not a snapshot of this format, is malformed, or was taken by an env of
            another configuration (an unknown product, another observation shape).
    """
    if not isinstance(snap, dict) or snap.get("version") != SNAPSHOT_VERSION:
        raise ValueError(f"not a snapshot of this env (version {SNAPSHOT_VERSION}): {str(snap)[:80]}")
    try:
        state = EpisodeState(
            np_random=snap["np_random"],
            np_random_seed=snap.get("np_random_seed"),
            repetition=int(snap["repetition"]),
            steps=int(snap["steps"]),
            product=str(snap["product"]),
            schedule=[(Conditions.from_dict(c), str(p)) for c, p in snap["schedule"]],
            abrupt=[bool(a) for a in snap["abrupt"]],
            obs=np.asarray(snap["obs"], dtype=np.float32),
        )
    except (KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"invalid snapshot: {exc}") from exc
    unknown = {p for _, p in state.schedule} - products
    if state.obs.shape != obs_shape or unknown or state.product not in products:
        raise ValueError("the snapshot was taken by an env of another configuration")
    return state
