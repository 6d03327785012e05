"""The 3-D chains' types: static structure and batched parameters (a leaf module).

The model/state split of MJX and Pinocchio: ``ChainModel`` is the structure
(joint types, axes, placements, names), frozen, hashable and static under
``jit``; ``ChainParams`` is a pytree of the inertial parameters that
Monte-Carlo batches. The algorithms (``jgsmc.plants.spatial``), the plant
(``jgsmc.plants.chain``), the loaders and the uncertainty model all import
these types, and this module imports none of them, as MJX keeps ``types.py``
apart from ``smooth.py``.

Frames (Pinocchio's): link i's frame is joint i's frame moved by q_i. Joint i's
frame sits at a fixed placement (R_T, p_T) in link i-1's frame (the base frame
for i = 1): columns of R_T are its axes in the parent frame, p_T its origin.
A revolute joint rotates by q_i about its unit ``axis`` (in its own frame), a
prismatic one translates by q_i along it. The flange (tip) frame is a fixed
placement in the last link's frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import jax.numpy as jnp
from jax import Array

JOINT_TYPES = ("revolute", "prismatic")
IDENTITY = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)

# Entries this close to 0 or +-1 are those numbers: cos(pi / 2) is 6e-17, not 0.
# Snapping is far below rounding of anything computed from them, and it lets the
# algorithms skip the multiplies (see spatial.py).
_SNAP = 1e-15


def _snap(x: float) -> float:
    x = float(x)
    for v in (0.0, 1.0, -1.0):
        if abs(x - v) <= _SNAP:
            return v
    return x


def _floats(values, size: int, what: str) -> tuple[float, ...]:
    out = tuple(_snap(v) for v in values)
    if len(out) != size or not all(math.isfinite(v) for v in out):
        raise ValueError(f"{what}: expected {size} finite numbers, got {values!r}")
    return out


def _check_rotation(r: tuple[float, ...], what: str) -> None:
    rows = (r[0:3], r[3:6], r[6:9])
    for i in range(3):
        for j in range(3):
            dot = sum(a * b for a, b in zip(rows[i], rows[j], strict=True))
            if abs(dot - (i == j)) > 1e-9:
                raise ValueError(f"{what} is not a rotation (R R^T != 1); pass an orthonormal 3x3")
    det = (
        r[0] * (r[4] * r[8] - r[5] * r[7])
        - r[1] * (r[3] * r[8] - r[5] * r[6])
        + r[2] * (r[3] * r[7] - r[4] * r[6])
    )
    if det < 0:
        raise ValueError(f"{what} is a reflection (det -1); pass a proper rotation")


@dataclass(frozen=True)
class ChainModel:
    """Static structure of an n-joint fixed-base serial chain (hashable; static under jit).

    joint_types:  per joint 'revolute' or 'prismatic'
    axes:         per joint the unit axis in the joint frame (3 floats)
    rotations:    per joint R_T, the joint frame's axes in the parent frame, row-major (9)
    translations: per joint p_T, the joint frame's origin in the parent frame (3)
    joint_names, link_names: default joint1.., link1..
    flange_rotation, flange_translation: the flange frame in the last link's frame
    gravity:      default gravity vector of ``ChainParams`` [m/s^2], base frame
    name:         the plant's name

    Numbers are stored as Python floats, those within 1e-15 of 0 or +-1 as exactly
    that (so the algorithms skip them); axes are normalised, rotations must be
    orthonormal to 1e-9 with det +1. A bad entry is a ``ValueError`` naming the joint.
    """

    joint_types: tuple[str, ...]
    axes: tuple[tuple[float, float, float], ...]
    rotations: tuple[tuple[float, ...], ...]
    translations: tuple[tuple[float, float, float], ...]
    joint_names: tuple[str, ...] = ()
    link_names: tuple[str, ...] = ()
    flange_rotation: tuple[float, ...] = IDENTITY
    flange_translation: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gravity: tuple[float, float, float] = (0.0, 0.0, -9.81)
    name: str = "chain"

    def __post_init__(self):
        n = len(self.joint_types)
        if n == 0:
            raise ValueError("ChainModel: no joints; a chain needs at least one joint")
        fix = object.__setattr__
        fix(self, "joint_types", tuple(map(str, self.joint_types)))
        names = tuple(map(str, self.joint_names)) or tuple(f"joint{i + 1}" for i in range(n))
        fix(self, "joint_names", names)
        links = tuple(map(str, self.link_names)) or tuple(f"link{i + 1}" for i in range(n))
        fix(self, "link_names", links)
        fix(self, "name", str(self.name))
        for field in ("axes", "rotations", "translations", "joint_names", "link_names"):
            if len(getattr(self, field)) != n:
                raise ValueError(
                    f"ChainModel.{field}: {len(getattr(self, field))} entries for {n} joints;"
                    " give one per joint"
                )
        axes, rots, trans = [], [], []
        for i, name in enumerate(self.joint_names):
            kind = self.joint_types[i]
            if kind not in JOINT_TYPES:
                raise ValueError(
                    f"joint {name!r}: type {kind!r} is not supported; use one of {JOINT_TYPES}"
                )
            axis = _floats(self.axes[i], 3, f"joint {name!r} axis")
            norm = math.hypot(*axis)
            if abs(norm - 1.0) > 1e-9:
                raise ValueError(f"joint {name!r}: axis {axis} is not a unit vector; normalise it")
            axis = tuple(_snap(a / norm) for a in axis)
            rot = _floats(self.rotations[i], 9, f"joint {name!r} placement rotation")
            _check_rotation(rot, f"joint {name!r} placement rotation")
            axes.append(axis)
            rots.append(rot)
            trans.append(_floats(self.translations[i], 3, f"joint {name!r} placement translation"))
        fix(self, "axes", tuple(axes))
        fix(self, "rotations", tuple(rots))
        fix(self, "translations", tuple(trans))
        fix(self, "flange_rotation", _floats(self.flange_rotation, 9, "flange rotation"))
        _check_rotation(self.flange_rotation, "flange rotation")
        fix(self, "flange_translation", _floats(self.flange_translation, 3, "flange translation"))
        fix(self, "gravity", _floats(self.gravity, 3, "gravity"))

    @property
    def n(self) -> int:
        return len(self.joint_types)

    @property
    def flange(self) -> tuple[tuple[float, ...], tuple[float, float, float]]:
        """The flange frame in the last link's frame: (rotation, row-major 9; translation)."""
        return self.flange_rotation, self.flange_translation


class ChainParams(NamedTuple):
    """Inertial parameters of a chain's links, as a pytree (what Monte-Carlo batches).

    mass:     (n,) link masses [kg]
    com:      (n, 3) centres of mass in the link frames [m]
    inertia:  (n, 6) inertia about the centre of mass in link axes [kg m^2],
              order (ixx, iyy, izz, ixy, ixz, iyz)
    armature: (n,) reflected rotor inertia G^2 J_m added to D's diagonal
              (Pinocchio's ``model.armature``) [kg m^2 or kg]
    gravity:  (3,) gravity vector in the base frame [m/s^2]
    """

    mass: Array
    com: Array
    inertia: Array
    armature: Array
    gravity: Array

    @property
    def n(self) -> int:
        return self.mass.shape[-1]


def chain_params(model: ChainModel, mass, com, inertia, armature=None, gravity=None) -> ChainParams:
    """``ChainParams`` from array-likes, shapes checked against ``model``; armature
    defaults to 0, gravity to ``model.gravity``."""
    n = model.n
    p = ChainParams(
        mass=jnp.asarray(mass, float),
        com=jnp.asarray(com, float),
        inertia=jnp.asarray(inertia, float),
        armature=jnp.zeros(n) if armature is None else jnp.asarray(armature, float),
        gravity=jnp.asarray(model.gravity if gravity is None else gravity, float),
    )
    for field, shape in zip(p._fields, ((n,), (n, 3), (n, 6), (n,), (3,)), strict=True):
        if getattr(p, field).shape != shape:
            raise ValueError(
                f"ChainParams.{field}: shape {getattr(p, field).shape}, expected {shape}"
                f" for the {n}-joint model {model.name!r}"
            )
    return p
