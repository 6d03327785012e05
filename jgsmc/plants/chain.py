"""Fixed-base serial chains in 3-D: static structure, batched parameters, and the plant.

The model/state split of MJX and Pinocchio: ``ChainModel`` is the structure
(joint types, axes, placements, names), frozen, hashable and static under
``jit``; ``ChainParams`` is a pytree of the inertial parameters that
Monte-Carlo batches; ``ChainPlant`` binds a model to the stage functions of
``jgsmc.plants.base.Plant`` (``mass_matrix``, ``coriolis``, ``gravity``,
``bias``, ``potential_energy``) so every controller and the rollout take it
unchanged.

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

import jax
import jax.numpy as jnp
from jax import Array

from jgsmc.fastmath import cos
from jgsmc.jointvec import JV, apply, like, stack_tree
from jgsmc.plants import spatial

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


def _sym(v: Array) -> Array:
    """(..., 6) packed (ixx, iyy, izz, ixy, ixz, iyz) -> (..., 3, 3)."""
    xx, yy, zz, xy, xz, yz = (v[..., k] for k in range(6))
    return jnp.stack(
        [jnp.stack([xx, xy, xz], -1), jnp.stack([xy, yy, yz], -1), jnp.stack([xz, yz, zz], -1)],
        -2,
    )


def _packed(m: Array) -> Array:
    return jnp.stack(
        [m[..., 0, 0], m[..., 1, 1], m[..., 2, 2], m[..., 0, 1], m[..., 0, 2], m[..., 1, 2]], -1
    )


def _shifted(inertia: Array, mass: Array, d: Array) -> Array:
    """Inertia (3, 3) about a point at -d from the centre of mass (parallel axis)."""
    return inertia + mass * (jnp.dot(d, d) * jnp.eye(3, dtype=d.dtype) - jnp.outer(d, d))


def add_payload(p: ChainParams, model: ChainModel, mass, com=None, inertia=None) -> ChainParams:
    """A rigid payload fixed to the flange, merged into the last link.

    mass [kg]; com (3,) its centre of mass in the flange frame (default the flange
    origin); inertia (6,) about its centre of mass in flange axes, packed like
    ``ChainParams.inertia`` (default 0: a point mass). The last link's mass, centre
    of mass and inertia about the new centre of mass become those of the rigid
    link-plus-payload (3-D parallel-axis theorem). Differentiable and vmappable
    in every argument but ``model``.
    """
    dtype = p.mass.dtype
    com = jnp.zeros(3, dtype) if com is None else com
    inertia = jnp.zeros(6, dtype) if inertia is None else inertia
    return _merge_payload(p, mass, com, inertia, model.flange_rotation, model.flange_translation)


def reflected_inertia(gear, rotor_inertia) -> Array:
    """The armature G^2 J_m [kg m^2] of a rotor of inertia J_m behind a gear of ratio G
    (joint speed = motor speed / G): what ``ChainParams.armature`` holds, Pinocchio's
    ``model.armature``."""
    gear = jnp.asarray(gear, float)
    return gear**2 * jnp.asarray(rotor_inertia, float)


def with_actuators(p: ChainParams, gear, rotor_inertia) -> ChainParams:
    """``p`` with the reflected rotor inertias G^2 J_m added to its armature."""
    return p._replace(armature=p.armature + reflected_inertia(gear, rotor_inertia))


def joint_torque_limits(gear=1.0, motor=None, joint=None, n: int | None = None) -> Array:
    """Joint torque limits [N m] from a motor-side limit (times |G|) and/or a joint-side
    one; the smaller where both are given, inf where neither is."""
    limits = []
    if motor is not None:
        limits.append(jnp.abs(jnp.asarray(gear, float)) * jnp.asarray(motor, float))
    if joint is not None:
        limits.append(jnp.asarray(joint, float))
    if not limits:
        return jnp.full(() if n is None else (n,), jnp.inf)
    out = limits[0] if len(limits) == 1 else jnp.minimum(*limits)
    return out if n is None else jnp.broadcast_to(out, (n,))


def _per_link(offset, width: int) -> Array:
    """A relative offset given per link (n,) or per entry (n, width), as (n, width)."""
    offset = jnp.asarray(offset)
    return offset[..., None] if offset.ndim == 1 else offset


def perturbed_params(nominal: ChainParams, u) -> ChainParams:
    """The true arm's constant part: ``nominal`` with the relative offsets of ``u`` (a
    ``jgsmc.scenario.ChainUncertainty``) and its flange payload applied.

    mass, armature: true = nominal (1 + offset), per link; com (n, 3) and inertia
    (n, 6) scale by (1 + offset), an offset given per link (n,) or per entry.
    Scaling a link's whole inertia keeps it physical. The payload (``payload_mass``,
    ``payload_com``, ``payload_inertia``, given in the frame ``mount_rotation``,
    ``mount_translation`` of the last link: the flange) is merged into the last link
    by the parallel-axis theorem. Differentiable in every field.
    """
    p = nominal._replace(
        mass=nominal.mass * (1 + u.mass_offset),
        com=nominal.com * (1 + _per_link(u.com_offset, 3)),
        inertia=nominal.inertia * (1 + _per_link(u.inertia_offset, 6)),
        armature=nominal.armature * (1 + u.armature_offset),
    )
    return _merge_payload(
        p, u.payload_mass, u.payload_com, u.payload_inertia, u.mount_rotation, u.mount_translation
    )


def _merge_payload(p: ChainParams, mass, com, inertia, rotation, translation) -> ChainParams:
    dtype = p.mass.dtype
    rf = jnp.asarray(rotation, dtype).reshape(3, 3)
    tf = jnp.asarray(translation, dtype)
    mass = jnp.asarray(mass, dtype)
    c_pay = tf + rf @ jnp.asarray(com, dtype)
    i_pay = rf @ _sym(jnp.asarray(inertia, dtype)) @ rf.T
    m_link, c_link, i_link = p.mass[-1], p.com[-1], _sym(p.inertia[-1])
    m_new = m_link + mass
    safe = jnp.where(m_new > 0, m_new, 1.0)
    c_new = jnp.where(m_new > 0, (m_link * c_link + mass * c_pay) / safe, c_link)
    i_new = _shifted(i_link, m_link, c_link - c_new) + _shifted(i_pay, mass, c_pay - c_new)
    return p._replace(
        mass=p.mass.at[-1].set(m_new),
        com=p.com.at[-1].set(c_new),
        inertia=p.inertia.at[-1].set(_packed(i_new)),
    )


def joint_friction(u, dq):
    """Joint friction [N m] of ``u`` (a ``ChainUncertainty``) at joint velocity dq:

    b_v dq + F_c s (1 + a s) + F_s exp(-(dq / v_s)^2) s,  s = tanh(dq / v_c)

    viscous b_v; smooth Coulomb F_c (``coulomb``, ``coulomb_vel`` v_c, as the planar
    arms) whose asymmetry a (``coulomb_asym``, |a| < 1) makes it F_c (1 + a) moving
    forward and F_c (1 - a) backward; Stribeck: the extra breakaway friction F_s
    (``stribeck``) fading over ``stribeck_vel`` v_s. Smooth, so differentiable.
    """
    s = apply(jnp.tanh, dq / u.coulomb_vel)
    x = dq / u.stribeck_vel
    stribeck = u.stribeck * apply(jnp.exp, -(x * x)) * s
    return u.viscous * dq + u.coulomb * s * (1 + u.coulomb_asym * s) + stribeck


def disturbance(u, t):
    """f(t) = b cos(v t + r), entering Eq. 1 as +f (Section 4.1's Delta f_i; any
    uncertainty with dist_amp, dist_freq, dist_phase: planar or chain)."""
    return u.dist_amp * apply(cos, u.dist_freq * t + u.dist_phase)


def _dtype_of(q):
    return jnp.result_type(q[0]) if isinstance(q, JV) else q.dtype


@dataclass(frozen=True)
class ChainPlant:
    """A ``ChainModel`` with the ``Plant`` stage functions; hashable, so static under jit.

    mass_matrix(p, q) -> (n, n)      D, by the CRBA, armature on the diagonal
    coriolis(p, q, dq) -> (n, n)     V, Christoffel symbols of D (dD/dt - 2V skew)
    gravity(p, q) -> (n,)            G = dP/dq, RNEA with dq = ddq = 0
    bias(p, q, dq) -> (n,)           V dq + G, RNEA with ddq = 0
    potential_energy(p, q) -> ()     P
    inverse_dynamics(p, q, dq, ddq)  tau, RNEA
    forward_dynamics(p, q, dq, tau)  ddq, ABA

    q, dq may be (n,) arrays or ``jgsmc.jointvec.JV``s (inside ``rollout``); the
    answer has their form. The plant also knows how its true arm departs from the
    nominal one (``static_true_params``, ``true_params``, ``external_torque``, for a
    ``jgsmc.scenario.ChainUncertainty``).
    """

    model: ChainModel
    per_scalar = True  # takes the rollout's per-scalar joint vectors (jgsmc.boundary)

    @property
    def name(self) -> str:
        return self.model.name

    @property
    def n(self) -> int:
        return self.model.n

    def mass_matrix(self, p: ChainParams, q: Array) -> Array:
        return _rows(spatial._crba(self.model, p, q), q)

    def coriolis(self, p: ChainParams, q: Array, dq: Array) -> Array:
        form = q
        p, q, dq = stack_tree((p, q, dq))
        dd = jax.jacfwd(self.mass_matrix, argnums=1)(p, q)  # dd[i, j, k] = dD_ij / dq_k
        # V_ij = sum_k 1/2 (dD_ij/dq_k + dD_ik/dq_j - dD_jk/dq_i) dq_k
        christoffel = 0.5 * (dd + jnp.swapaxes(dd, 1, 2) - jnp.transpose(dd, (2, 0, 1)))
        v = christoffel @ dq
        return like(tuple(tuple(v[i, j] for j in range(self.n)) for i in range(self.n)), form)

    def gravity(self, p: ChainParams, q: Array) -> Array:
        return _vector(spatial._rnea(self.model, p, q, None, None), q)

    def bias(self, p: ChainParams, q: Array, dq: Array) -> Array:
        return _vector(spatial._rnea(self.model, p, q, dq, None), q)

    def potential_energy(self, p: ChainParams, q: Array) -> Array:
        return spatial.potential_energy(self.model, p, q)

    def inverse_dynamics(self, p: ChainParams, q: Array, dq: Array, ddq: Array) -> Array:
        if isinstance(q, JV):
            return _vector(spatial._rnea(self.model, p, q, dq, ddq), q)
        return spatial.rnea(self.model, p, q, dq, ddq)

    def forward_dynamics(self, p: ChainParams, q: Array, dq: Array, tau: Array) -> Array:
        if isinstance(q, JV):
            return _vector(spatial._aba(self.model, p, q, dq, tau), q)
        return spatial.aba(self.model, p, q, dq, tau)


def _fixed(x, dtype):
    return jnp.asarray(x, dtype) if isinstance(x, float) else x


def _vector(values, q):
    """Scalars of the per-scalar algorithms in q's form (a JV, or a stacked (n,) array)."""
    if isinstance(q, JV):
        dtype = _dtype_of(q)
        return JV(_fixed(x, dtype) for x in values)
    return spatial._stack(values, q)


def _rows(rows, q):
    """A matrix of scalars in q's form (a JV of JVs, or a stacked (n, n) array)."""
    if isinstance(q, JV):
        dtype = _dtype_of(q)
        return JV(JV(_fixed(x, dtype) for x in row) for row in rows)
    return jnp.stack([spatial._stack(row, q) for row in rows])
