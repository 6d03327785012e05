"""The plant interface: a record of pure functions of (params, q, dq).

A ``Plant`` is static (hashable; pass it as a static argument to ``jit``);
its parameters are the ``ArmParams`` pytree that travels as data. This is the
model/state split of MJX and Pinocchio: the same ``Plant`` serves the
controller's nominal model and the scenario's true arm, which differ only in
the parameters they are called with.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple, Protocol, runtime_checkable

from jax import Array

from jgsmc.plants.params import ArmParams


class Plant(NamedTuple):
    """Rigid-body model of an arm, D(q) q'' + V(q, q') q' + G(q) = tau (Eq. 1).

    mass_matrix(p, q) -> (n, n)       D, symmetric positive definite
    coriolis(p, q, dq) -> (n, n)      V, with dD/dt - 2V skew-symmetric
    gravity(p, q) -> (n,)             G = dP/dq
    bias(p, q, dq) -> (n,)            V dq + G (a plant may compute it faster)
    potential_energy(p, q) -> ()      P

    Each function takes q, dq as (n,) arrays and the parameters pytree ``p``
    (``ArmParams``); write them in plain ``jax.numpy``. ``per_scalar``: leave
    it False; the built-in arms set it, for functions that also take the
    rollout's internal per-scalar form (``jgsmc.boundary``).
    """

    name: str
    mass_matrix: Callable[[ArmParams, Array], Array]
    coriolis: Callable[[ArmParams, Array, Array], Array]
    gravity: Callable[[ArmParams, Array], Array]
    bias: Callable[[ArmParams, Array, Array], Array]
    potential_energy: Callable[[ArmParams, Array], Array]
    per_scalar: bool = False


@runtime_checkable
class PlantModel(Protocol):
    """What the rollout and the laws need of an arm model: ``Plant`` records the
    functions of the planar arms; ``jgsmc.plants.chain.ChainPlant`` (3-D serial
    chains) has them as methods. Each takes the parameters pytree ``p`` and
    q, dq as (n,) arrays and answers in arrays: (n, n) matrices, (n,) vectors,
    () energies. ``rollout``, ``montecarlo`` and the tuning loss call a model
    with arrays unless it has ``per_scalar = True`` (``jgsmc.boundary``)."""

    name: str

    def mass_matrix(self, p: Any, q: Any) -> Any:
        """D(q), (n, n), symmetric positive definite."""

    def coriolis(self, p: Any, q: Any, dq: Any) -> Any:
        """V(q, dq), (n, n), with dD/dt - 2V skew-symmetric."""

    def gravity(self, p: Any, q: Any) -> Any:
        """G(q) = dP/dq, (n,)."""

    def bias(self, p: Any, q: Any, dq: Any) -> Any:
        """V dq + G, (n,)."""

    def potential_energy(self, p: Any, q: Any) -> Any:
        """P(q), ()."""
