"""Gains <-> a flat vector of unconstrained variables, the space the optimisers search.

Every entry of a law's gains NamedTuple (each joint of a diagonal gain is its
own entry, named like ``rho[1]``) is either frozen at its starting value or
free. A free entry x with lower bound a (default 0: every gain is positive)
and optional upper bound b is the image of an unconstrained theta:

    'log':       x = a + exp(theta)            x = exp(ln a + (ln b - ln a) s(theta))
    'softplus':  x = a + softplus(theta)       x = a + (b - a) s(theta)
                 (no upper bound)              (with one; s = the logistic sigmoid)

so any theta is a valid gain and Adam's steps are relative changes ('log').
The same map serves every law (GSMC, SMC, robust, PD), which keeps the
comparisons fair. The flat vector holds only the free entries: forward-mode
differentiation and CMA-ES see exactly the dimensions being tuned.
"""

from __future__ import annotations

import dataclasses
import math
import re
from collections.abc import Callable, Iterable, Mapping

import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

from jgsmc.errors import invalid

TRANSFORMS = ("log", "softplus")
_ENTRY = re.compile(r"^(\w+)(?:\[(\d+)\])?$")


@dataclasses.dataclass(frozen=True, eq=False)
class GainMap:
    """The bijection for one law's gains. Arrays are flat over every entry (free or not).

    names: entry names (``gamma[0]``, ..., ``zeta``); base: starting values
    (kept for frozen entries); free: which entries the vector holds;
    lower, upper: bounds (upper inf = none); transform: 'log' or 'softplus';
    unravel: flat array -> gains NamedTuple (``jax.flatten_util.ravel_pytree``).
    """

    names: tuple[str, ...]
    base: np.ndarray
    free: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    transform: str
    unravel: Callable

    @property
    def free_names(self) -> tuple[str, ...]:
        return tuple(n for n, f in zip(self.names, self.free, strict=True) if f)

    @property
    def size(self) -> int:
        """Number of free entries: the length of theta."""
        return int(self.free.sum())


def entry_names(gains) -> tuple[str, ...]:
    """``rho[0]``, ``rho[1]``, ``zeta``: one name per scalar entry, in ravel order."""
    names = []
    for field, value in gains._asdict().items():
        size = int(np.size(value))
        names += [field] if np.ndim(value) == 0 else [f"{field}[{j}]" for j in range(size)]
    return tuple(names)


def gain_map(
    gains,
    *,
    frozen: Iterable[str] = (),
    bounds: Mapping[str, tuple[float, float]] | None = None,
    transform: str = "log",
    where: str = "tuning",
) -> GainMap:
    """Build the map for ``gains`` (a gains NamedTuple, its values the starting point).

    frozen: gain names (``kappa``) or entries (``rho[1]``) held fixed.
    bounds: name or entry -> (lower, upper); an entry's own bound wins over
    its gain's. Raises ``ValueError`` (fields under ``where``) for unknown
    names, empty intervals, or a starting value not strictly inside its bounds.
    """
    if transform not in TRANSFORMS:
        raise invalid(f"{where}.transform", f"unknown {transform!r}", f"use one of {TRANSFORMS}")
    flat, unravel = ravel_pytree(gains)
    names = entry_names(gains)
    base = np.asarray(flat, dtype=np.float64)
    free = ~_select(names, frozen, f"{where}.frozen")
    lower, upper = np.zeros(base.size), np.full(base.size, math.inf)
    # Whole-gain bounds first, so an entry's own bound overrides them.
    for key, pair in sorted((bounds or {}).items(), key=lambda kv: "[" in kv[0]):
        lo, hi = _pair(pair, f"{where}.bounds.{key}")
        mask = _select(names, [key], f"{where}.bounds")
        lower[mask], upper[mask] = lo, hi
    gm = GainMap(names, base, free, lower, upper, transform, unravel)
    _check_start(gm, where)
    return gm


def _select(names: tuple[str, ...], keys: Iterable[str], where: str) -> np.ndarray:
    """Boolean mask of the entries that ``keys`` (gain or entry names) name."""
    mask = np.zeros(len(names), bool)
    gains = {n.split("[")[0] for n in names}
    for key in keys:
        m = _ENTRY.match(str(key))
        hits = [
            i
            for i, n in enumerate(names)
            if n == key or (m and not m[2] and n.split("[")[0] == key)
        ]
        if not hits:
            known = ", ".join(sorted(gains))
            raise invalid(where, f"unknown gain {key!r}", f"use one of {known} (or e.g. rho[1])")
        mask[hits] = True
    return mask


def _pair(pair, where: str) -> tuple[float, float]:
    ok = isinstance(pair, (list, tuple)) and len(pair) == 2
    ok = ok and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in pair)
    if not ok:
        raise invalid(where, f"is {pair!r}, expected [lower, upper]", "write e.g. [1.0, 500.0]")
    lo, hi = float(pair[0]), float(pair[1])
    if not (math.isfinite(lo) and lo >= 0 and hi > lo) or math.isnan(hi):
        raise invalid(
            where,
            f"[{lo}, {hi}] is not an interval 0 <= lower < upper",
            "give 0 <= lower < upper (upper may be inf)",
        )
    return lo, hi


def _check_start(gm: GainMap, where: str) -> None:
    for i in np.flatnonzero(gm.free):
        x, lo, hi = gm.base[i], gm.lower[i], gm.upper[i]
        if not lo < x < hi:
            raise invalid(
                f"{where}.bounds.{gm.names[i]}",
                f"the starting value {x:g} is not strictly inside ({lo:g}, {hi:g})",
                f"widen the bounds or freeze {gm.names[i]}",
            )
        if gm.transform == "log" and math.isfinite(hi) and lo <= 0:
            raise invalid(
                f"{where}.bounds.{gm.names[i]}",
                f"a bounded 'log' map needs lower > 0, got {lo:g}",
                "give a positive lower bound or use transform = 'softplus'",
            )


def _groups(gm: GainMap) -> tuple[np.ndarray, np.ndarray]:
    """Positions within theta of the unbounded and the bounded free entries (static)."""
    bounded = np.isfinite(gm.upper[gm.free])
    return np.flatnonzero(~bounded), np.flatnonzero(bounded)


def constrain(gm: GainMap, theta) -> tuple:
    """theta (k,) -> the gains NamedTuple, frozen entries at their starting values."""
    theta = jnp.asarray(theta)
    lo, hi = gm.lower[gm.free], gm.upper[gm.free]
    ub, bd = _groups(gm)
    x = jnp.zeros_like(theta)
    # Each group computed on its own entries only: no where() over both branches,
    # so no NaN from log(0) can leak into a gradient.
    t = theta[ub]
    grow = jnp.exp(t) if gm.transform == "log" else jax.nn.softplus(t)
    x = x.at[ub].set(lo[ub] + grow)
    s = jax.nn.sigmoid(theta[bd])
    if gm.transform == "log":
        x = x.at[bd].set(jnp.exp(np.log(lo[bd]) + np.log(hi[bd] / lo[bd]) * s))
    else:
        x = x.at[bd].set(lo[bd] + (hi[bd] - lo[bd]) * s)
    full = jnp.asarray(gm.base, theta.dtype).at[np.flatnonzero(gm.free)].set(x)
    return gm.unravel(full)


def unconstrain(gm: GainMap, gains=None) -> np.ndarray:
    """The gains NamedTuple (default: the starting gains) -> theta (k,), float64 numpy."""
    flat = gm.base if gains is None else np.asarray(ravel_pytree(gains)[0], np.float64)
    x, lo, hi = flat[gm.free], gm.lower[gm.free], gm.upper[gm.free]
    ub, bd = _groups(gm)
    theta = np.zeros(x.size)
    y = x[ub] - lo[ub]
    # softplus^-1(y) = log(expm1(y)), written so that large y does not overflow.
    theta[ub] = np.log(y) if gm.transform == "log" else y + np.log(-np.expm1(-y))
    if gm.transform == "log":
        s = np.log(x[bd] / lo[bd]) / np.log(hi[bd] / lo[bd])
    else:
        s = (x[bd] - lo[bd]) / (hi[bd] - lo[bd])
    theta[bd] = np.log(s) - np.log1p(-s)
    return theta


def describe(gm: GainMap) -> list[str]:
    """One line per entry for reports: name, start, free or frozen, bounds."""
    lines = []
    for i, name in enumerate(gm.names):
        state = "free" if gm.free[i] else "frozen"
        lines.append(f"{name} = {gm.base[i]:g} ({state}, [{gm.lower[i]:g}, {gm.upper[i]:g}])")
    return lines


def gains_to_dict(gains) -> dict:
    """A gains NamedTuple as plain numbers: scalars stay scalars, arrays become lists."""
    out = {}
    for k, v in gains._asdict().items():
        a = np.asarray(v, dtype=float)
        out[k] = float(a) if a.ndim == 0 else [float(x) for x in a.ravel()]
    return out


__all__ = [
    "TRANSFORMS",
    "GainMap",
    "constrain",
    "describe",
    "entry_names",
    "gain_map",
    "gains_to_dict",
    "unconstrain",
]
