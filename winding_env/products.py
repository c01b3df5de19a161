"""Products: the winding tasks a cell makes (core size, core placement, winding speed, layers), as data.

A :class:`Product` defines the task's reference: changing it re-plans (once; planned references
are cached on disk by their task), so it is not a plant condition. ``TetraWinding-v0`` winds the
paper's product, ``"tetra80"``; ``gym.make("TetraWinding-v0", product="tetra120")`` selects
another, and a scenario may switch products mid-episode (:mod:`winding_env.scenarios`): the line
changes product and the tuner sees it only through the KPIs (and ``info["product"]``).

The presets (:data:`PRODUCTS`):

* ``tetra80``: the paper's core, 80 mm edge, centroid (-0.70, -0.17, 0.30) m, 0.2 m/s, 4 layers;
* ``tetra60`` and ``tetra120``: 60 and 120 mm edges at the same place;
* ``tetra80-side``: the 80 mm core at a second placement, on the robot's other side and lower
  (centroid (-0.35, -0.60, 0.20) m), where the arm winds it in another configuration;
* ``tetra80-fast``: the 80 mm core wound at 0.3 m/s (speed factor 1.5: production wants shorter
  cycles);
* ``tetra80-2layers``: the 80 mm core with 2 layers (a lighter part).

A user adds a product by building a :class:`Product` (and, to name it, registering it with
:func:`register_product`); every product's reference is planned and checked by the planner
(clearances, limits) the first time it is used.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import asdict, dataclass
from typing import Any

from winding_env.geometry import TetrahedralCore
from winding_env.reference import TaskConfig

#: Cruise TCP speed of the paper's task, m/s (speed factor 1).
NOMINAL_SPEED = 0.20


def _real(value: object) -> bool:
    """A finite real number (numpy scalars included; bools, strings and arrays are not)."""
    return isinstance(value, numbers.Real) and not isinstance(value, bool) and math.isfinite(value)


@dataclass(frozen=True)
class Product:
    """One winding task.

    Attributes:
        edge_length: Edge of the tetrahedral core, m.
        core_center: Centroid of the core in the robot base frame, m.
        tcp_speed: Cruise TCP speed, m/s (``tcp_speed / 0.2`` is the speed factor).
        layers: Winding layers.

    Raises:
        ValueError: On a non-physical value (edge outside [20, 300] mm, speed outside
            [0.02, 1] m/s, layers outside [1, 20], a centre coordinate not finite or beyond 1.5 m).
    """

    edge_length: float = 0.08
    core_center: tuple[float, float, float] = TetrahedralCore.center
    tcp_speed: float = NOMINAL_SPEED
    layers: int = 4

    def __post_init__(self) -> None:
        if not (_real(self.edge_length) and 0.02 <= self.edge_length <= 0.3):
            raise ValueError(f"edge_length must lie in [0.02, 0.3] m, got {self.edge_length!r}")
        center = self.core_center
        if isinstance(center, str | bytes) or not hasattr(center, "__len__") or len(center) != 3 \
                or not all(_real(c) and abs(c) <= 1.5 for c in center):
            raise ValueError(f"core_center must be three finite coordinates in m, each within 1.5 m of the robot "
                             f"base, got {center!r}")
        if not (_real(self.tcp_speed) and 0.02 <= self.tcp_speed <= 1.0):
            raise ValueError(f"tcp_speed must lie in [0.02, 1.0] m/s, got {self.tcp_speed!r}")
        if not (_real(self.layers) and int(self.layers) == self.layers and 1 <= self.layers <= 20):
            raise ValueError(f"layers must be an integer in [1, 20], got {self.layers!r}")
        object.__setattr__(self, "core_center", tuple(float(c) for c in self.core_center))
        object.__setattr__(self, "edge_length", float(self.edge_length))
        object.__setattr__(self, "tcp_speed", float(self.tcp_speed))
        object.__setattr__(self, "layers", int(self.layers))

    @property
    def speed_factor(self) -> float:
        """Cruise speed relative to the paper's 0.2 m/s."""
        return self.tcp_speed / NOMINAL_SPEED

    def task(self, edges: int | None = None, layers: int | None = None) -> TaskConfig:
        """The :class:`TaskConfig` of this product (``edges``/``layers`` override for short test tasks)."""
        cx, cy, cz = self.core_center
        return TaskConfig(
            core=TetrahedralCore(edge_length=self.edge_length, center=(cx, cy, cz)),
            layers=self.layers if layers is None else int(layers),
            edges=edges,
            tcp_speed=self.tcp_speed,
        )

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict."""
        d = asdict(self)
        d["core_center"] = list(self.core_center)
        return d


#: Named products (see the module docstring).
PRODUCTS: dict[str, Product] = {
    "tetra80": Product(),
    "tetra60": Product(edge_length=0.06),
    "tetra120": Product(edge_length=0.12),
    "tetra80-side": Product(core_center=(-0.35, -0.60, 0.20)),
    "tetra80-fast": Product(tcp_speed=0.30),
    "tetra80-2layers": Product(layers=2),
}

#: The product of ``TetraWinding-v0``.
DEFAULT_PRODUCT = "tetra80"


def get_product(product: str | Product) -> Product:
    """A product by name, or the product itself.

    Raises:
        ValueError: On an unknown name (the message lists the known ones).
    """
    if isinstance(product, Product):
        return product
    if not isinstance(product, str) or product not in PRODUCTS:
        raise ValueError(f"unknown product {product!r}; known: {', '.join(sorted(PRODUCTS))}")
    return PRODUCTS[product]


def register_product(name: str, product: Product) -> None:
    """Make ``product`` selectable by ``name`` (in this process).

    Raises:
        ValueError: If the name is taken by a different product or is not a non-empty string, or
            ``product`` is not a :class:`Product`.
    """
    if not isinstance(name, str) or not name:
        raise ValueError(f"a product name must be a non-empty string, got {name!r}")
    if not isinstance(product, Product):
        raise ValueError(f"product must be a winding_env.products.Product, got {product!r}")
    if name in PRODUCTS and PRODUCTS[name] != product:
        raise ValueError(f"product {name!r} is already registered as {PRODUCTS[name]}")
    PRODUCTS[name] = product
