"""Plain-array laws and arms inside the per-scalar rollout.

The public contract of a law (``Controller.output``) and of an arm (``Plant``,
``PlantModel``) is plain arrays: q, dq, the reference's fields and the gains'
per-joint leaves are (n,) arrays, mass matrices (n, n). Inside ``rollout``
every per-joint quantity is a tuple of scalars instead (``jgsmc.jointvec``),
which lets XLA fuse a whole RK4 step under ``vmap``. The built-in laws and arms
are written to take either form and say so with a class attribute
``per_scalar = True`` (a ``Plant`` record: its ``per_scalar`` field).

Anything that does not declare it is wrapped here at the rollout's boundary:
its inputs are stacked into arrays before the call and its (n,) and (n, n)
answers split back into scalars after it. The same numbers flow through; only
the stacking and slicing between the two forms is added (docs/performance.md,
"Plain-array laws and arms", measures it).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import jax.numpy as jnp

from jgsmc.controllers.base import ControlOutput, HasDiagnostics
from jgsmc.jointvec import JV, split, stack_tree


def declares_per_scalar(obj) -> bool:
    """Whether ``obj`` (a law or an arm) takes the per-scalar form itself."""
    return bool(getattr(obj, "per_scalar", False))


def to_arrays(*args):
    """``args`` with every per-scalar joint vector (and matrix) stacked into an array."""
    return stack_tree(args)


def to_scalars(tree, n: int):
    """Every (n,) leaf of ``tree`` as a JV and every (n, n) leaf as a JV of JVs
    (a matrix the per-scalar linear algebra reads); other leaves unchanged."""
    import jax

    def one(a):
        shape = jnp.shape(a)
        if shape == (n,):
            return split(a)
        if shape == (n, n):
            return JV(split(a[i]) for i in range(n))
        return a

    return jax.tree.map(one, tree, is_leaf=lambda x: isinstance(x, JV))


@dataclass(frozen=True)
class ArrayPlant:
    """A plain-array arm seen by the per-scalar rollout (hashable as its arm is)."""

    inner: Any
    per_scalar = True

    @property
    def name(self) -> str:
        return self.inner.name

    def _call(self, fn, q, *args):
        out = getattr(self.inner, fn)(*to_arrays(*args))
        return to_scalars(out, len(q)) if isinstance(q, JV) else out

    def mass_matrix(self, p, q):
        return self._call("mass_matrix", q, p, q)

    def coriolis(self, p, q, dq):
        return self._call("coriolis", q, p, q, dq)

    def gravity(self, p, q):
        return self._call("gravity", q, p, q)

    def bias(self, p, q, dq):
        return self._call("bias", q, p, q, dq)

    def potential_energy(self, p, q):
        return self._call("potential_energy", q, p, q)


@dataclass(frozen=True)
class ArrayLaw:
    """A plain-array law seen by the per-scalar rollout: stacks what it gets,
    splits what it answers (its torque, its state's derivative, its surface)."""

    inner: Any
    per_scalar = True

    def init(self, gains, nominal, t0, q0, dq0):
        out = self.inner.init(*to_arrays(gains, nominal), t0, *to_arrays(q0, dq0))
        return to_scalars(out, len(q0)) if isinstance(q0, JV) else out

    def output(self, gains, state, t, q, dq, ref, nominal) -> ControlOutput:
        g, s = to_arrays(gains, state)
        out = self.inner.output(g, s, t, *to_arrays(q, dq, ref, nominal))
        return to_scalars(out, len(q)) if isinstance(q, JV) else out


@dataclass(frozen=True)
class ArrayLawWithDiagnostics(ArrayLaw):
    """``ArrayLaw`` of a law with GSMC-style diagnostics (``HasDiagnostics``)."""

    def diagnostics(self, gains, state, out, dq, ddq_true, d_true):
        return self.inner.diagnostics(*to_arrays(gains, state, out, dq, ddq_true, d_true))


def per_scalar_plant(plant):
    """``plant`` itself if it declares the per-scalar form, else wrapped."""
    return plant if declares_per_scalar(plant) else ArrayPlant(plant)


def per_scalar_law(law):
    """``law`` in the per-scalar form: itself if it declares it (with its nominal
    model, a dataclass field ``plant``, wrapped if that model does not), else wrapped."""
    if not declares_per_scalar(law):
        return (ArrayLawWithDiagnostics if isinstance(law, HasDiagnostics) else ArrayLaw)(law)
    model = getattr(law, "plant", None)
    if model is not None and dataclasses.is_dataclass(law) and not declares_per_scalar(model):
        return dataclasses.replace(law, plant=ArrayPlant(model))
    return law


__all__ = [
    "ArrayLaw",
    "ArrayLawWithDiagnostics",
    "ArrayPlant",
    "declares_per_scalar",
    "per_scalar_law",
    "per_scalar_plant",
    "to_arrays",
    "to_scalars",
]
