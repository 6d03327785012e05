"""Denavit-Hartenberg tables to ``ChainModel`` and ``ChainParams``.

One row per joint, ``DH(a, alpha, d, theta, kind)``; the joint variable q_i is
added to ``theta`` (revolute) or to ``d`` (prismatic), so the other one of the
two is the row's constant and ``theta`` / ``d`` double as the joint offset.

standard (Denavit-Hartenberg; Corke's ``DHRobot``): frame i-1 to frame i is
    Rz(theta_i) Tz(d_i) Tx(a_i) Rx(alpha_i), joint i moving about / along z_{i-1};
    DH frame i sits at the distal end of link i.
modified (Craig; Corke's ``DHRobot`` with ``mdh``): frame i-1 to frame i is
    Rx(alpha_{i-1}) Tx(a_{i-1}) Rz(theta_i) Tz(d_i), the row i holding a_{i-1},
    alpha_{i-1}; DH frame i sits at joint i.

In a ``ChainModel`` link i's frame is joint i's frame moved by q_i (Pinocchio's
convention). For the modified convention that is DH frame i. For the standard
one it is frame i-1 turned by q_i about z_{i-1} (or slid along it), and DH frame
i is at ``T_i = Rz(theta_i) Tz(d_i) Tx(a_i) Rx(alpha_i)`` (constants of row i)
in it; ``T_i`` is also the placement of joint i + 1 and, for the last link, the
flange. ``params_from_dh`` moves inertial data given in the DH frames (as
tables such as Corke's list them) into the link frames.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from jgsmc.plants.chain import ChainModel, ChainParams, chain_params

CONVENTIONS = ("standard", "modified")


class DH(NamedTuple):
    """One row of a DH table [m, rad]; q is added to ``theta`` (revolute) or ``d`` (prismatic)."""

    a: float = 0.0
    alpha: float = 0.0
    d: float = 0.0
    theta: float = 0.0
    kind: str = "revolute"


def _rz(t: float) -> np.ndarray:
    c, s = math.cos(t), math.sin(t)
    return np.array(
        [[c, -s, 0.0, 0.0], [s, c, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]]
    )


def _rx(t: float) -> np.ndarray:
    c, s = math.cos(t), math.sin(t)
    return np.array(
        [[1.0, 0.0, 0.0, 0.0], [0.0, c, -s, 0.0], [0.0, s, c, 0.0], [0.0, 0.0, 0.0, 1.0]]
    )


def _tr(x: float, y: float, z: float) -> np.ndarray:
    t = np.eye(4)
    t[:3, 3] = (x, y, z)
    return t


def _check(rows: Sequence[DH], convention: str) -> list[DH]:
    if convention not in CONVENTIONS:
        raise ValueError(f"DH convention {convention!r} is not known; use one of {CONVENTIONS}")
    rows = [DH(*r) if not isinstance(r, DH) else r for r in rows]
    if not rows:
        raise ValueError("DH table: no rows; give one row per joint")
    for i, r in enumerate(rows):
        if r.kind not in ("revolute", "prismatic"):
            raise ValueError(
                f"DH row {i}: kind {r.kind!r} is not supported; use 'revolute' or 'prismatic'"
            )
    return rows


def _pose(transform) -> np.ndarray:
    """A (rotation 3x3, translation 3) pair, or a 4x4, or None (identity) -> 4x4."""
    if transform is None:
        return np.eye(4)
    if isinstance(transform, tuple | list) and len(transform) == 2:
        t = np.eye(4)
        t[:3, :3] = np.asarray(transform[0], float).reshape(3, 3)
        t[:3, 3] = np.asarray(transform[1], float)
        return t
    t = np.asarray(transform, float)
    if t.shape != (4, 4):
        raise ValueError(
            "a base / tool transform is a 4x4 matrix or a (rotation, translation) pair"
        )
    return t


def _distal(r: DH) -> np.ndarray:
    """Standard DH: the constant part of row r, from link i's frame to DH frame i."""
    return _rz(r.theta) @ _tr(0.0, 0.0, r.d) @ _tr(r.a, 0.0, 0.0) @ _rx(r.alpha)


def _proximal(r: DH) -> np.ndarray:
    """Modified DH: joint i's frame in link i-1's frame (DH frame i-1)."""
    return _rx(r.alpha) @ _tr(r.a, 0.0, 0.0) @ _rz(r.theta) @ _tr(0.0, 0.0, r.d)


def chain_from_dh(
    rows: Sequence[DH],
    convention: str = "standard",
    *,
    base=None,
    tool=None,
    gravity: Sequence[float] = (0.0, 0.0, -9.81),
    joint_names: Sequence[str] = (),
    link_names: Sequence[str] = (),
    name: str = "dh",
) -> ChainModel:
    """A ``ChainModel`` from a DH table.

    ``base``: DH frame 0 in the world (base) frame; ``tool``: the flange in the
    last DH frame (frame n). Each a 4x4 or a (rotation, translation) pair;
    default identity. The joint axis is z of its DH frame in both conventions.
    """
    rows = _check(rows, convention)
    base, tool = _pose(base), _pose(tool)
    placements, prev = [], base  # prev: link i-1's frame to the frame joint i is placed from
    for r in rows:
        if convention == "standard":
            placements.append(prev)
            prev = _distal(r)
        else:
            placements.append(prev @ _proximal(r))
            prev = np.eye(4)
        # The theta (revolute) / d (prismatic) constant of a standard row is in T_i;
        # a modified row's is in the placement: both commute with the joint's motion.
    flange = prev @ tool
    return ChainModel(
        joint_types=tuple(r.kind for r in rows),
        axes=tuple((0.0, 0.0, 1.0) for _ in rows),
        rotations=tuple(tuple(t[:3, :3].ravel()) for t in placements),
        translations=tuple(tuple(t[:3, 3]) for t in placements),
        joint_names=tuple(joint_names),
        link_names=tuple(link_names),
        flange_rotation=tuple(flange[:3, :3].ravel()),
        flange_translation=tuple(flange[:3, 3]),
        gravity=tuple(gravity),
        name=name,
    )


def dh_frames(rows: Sequence[DH], convention: str = "standard") -> list[np.ndarray]:
    """Per link the 4x4 pose of its DH frame in its ``ChainModel`` link frame."""
    rows = _check(rows, convention)
    return [_distal(r) if convention == "standard" else np.eye(4) for r in rows]


def params_from_dh(
    rows: Sequence[DH],
    mass,
    com,
    inertia,
    *,
    convention: str = "standard",
    armature=None,
    gravity: Sequence[float] = (0.0, 0.0, -9.81),
) -> ChainParams:
    """``ChainParams`` from inertial data given in the DH link frames.

    mass (n,) [kg]; com (n, 3) the centre of mass of link i in DH frame i [m];
    inertia (n, 6) about the centre of mass in DH frame i's axes, packed
    (ixx, iyy, izz, ixy, ixz, iyz) (note: Corke's ``I`` vectors are ordered
    (ixx, iyy, izz, ixy, iyz, ixz)); armature (n,) G^2 J_m.
    """
    frames = dh_frames(rows, convention)
    n = len(frames)
    com = np.asarray(com, float).reshape(n, 3)
    inertia = np.asarray(inertia, float).reshape(n, 6)
    com_link, inertia_link = np.empty((n, 3)), np.empty((n, 6))
    for i, t in enumerate(frames):
        r = t[:3, :3]
        xx, yy, zz, xy, xz, yz = inertia[i]
        full = r @ np.array([[xx, xy, xz], [xy, yy, yz], [xz, yz, zz]]) @ r.T
        com_link[i] = r @ com[i] + t[:3, 3]
        inertia_link[i] = (full[0, 0], full[1, 1], full[2, 2], full[0, 1], full[0, 2], full[1, 2])
    model = chain_from_dh(rows, convention, gravity=gravity)
    return chain_params(model, mass, com_link, inertia_link, armature, gravity)
