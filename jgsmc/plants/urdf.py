"""URDF -> (``ChainModel``, ``ChainParams``) for a fixed-base serial chain.

The chain is the path of joints from a root link down to a ``tip`` link. Its
revolute, continuous and prismatic joints are the chain's joints; fixed joints
(and joints named in ``lock``, frozen at a value) weld their child link to its
parent, and every link welded to a moving link is merged into that link's
inertia, with its centre of mass and inertia moved into the link's frame
(rotation, then the parallel-axis theorem). Links welded to the root are the
fixed base and do not enter the dynamics; neither does anything attached to
the base through other joints (it cannot exert forces on a chain whose base is
fixed).

Refused with a ``ValueError`` that names the joint or link and the fix: a tip
or root that is not in the file, a tip that is not below the root, a joint of
any other type (floating, planar) on the path, a moving joint that branches off
the chain (lock it or exclude its link), a mimic joint on the chain, and a
moving link without an ``<inertial>`` (a link welded on by a fixed joint may
leave it out: it is then a massless frame, as URDF's default).

The parser is ``yourdfpy`` (optional: ``pip install 'jgsmc[urdf]'``), imported
only when a URDF is loaded.
"""

from __future__ import annotations

import io
import math
import os
from collections import defaultdict
from collections.abc import Iterable, Mapping, Sequence

import numpy as np

from jgsmc.plants.chain import ChainModel, ChainParams, chain_params

MOVING = ("revolute", "continuous", "prismatic")


def _parse(source):
    try:
        import yourdfpy
    except ImportError as err:
        raise ImportError(
            "loading a URDF needs the optional dependency yourdfpy: pip install 'jgsmc[urdf]'"
            " (or pip install yourdfpy)"
        ) from err
    options = dict(
        build_scene_graph=False,
        build_collision_scene_graph=False,
        load_meshes=False,
        load_collision_meshes=False,
    )
    if isinstance(source, str) and source.lstrip().startswith("<"):
        return yourdfpy.URDF.load(io.BytesIO(source.encode()), **options)
    path = os.fspath(source)
    if not os.path.isfile(path):
        raise ValueError(f"URDF file {path!r} does not exist; pass a URDF path or its XML text")
    return yourdfpy.URDF.load(path, **options)


def _origin(m) -> np.ndarray:
    return np.eye(4) if m is None else np.asarray(m, float)


def _axis(joint) -> np.ndarray:
    axis = np.array([1.0, 0.0, 0.0]) if joint.axis is None else np.asarray(joint.axis, float)
    norm = float(np.linalg.norm(axis))
    if norm == 0.0 or not math.isfinite(norm):
        raise ValueError(
            f"joint {joint.name!r}: axis {axis.tolist()} has no direction; fix <axis xyz>"
        )
    return axis / norm


def _motion(joint, value: float) -> np.ndarray:
    """The 4x4 motion of a joint frozen at ``value``."""
    t = np.eye(4)
    if value == 0.0 or joint.type == "fixed":
        return t
    a = _axis(joint)
    if joint.type == "prismatic":
        t[:3, 3] = a * value
    else:
        k = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
        t[:3, :3] = np.eye(3) + math.sin(value) * k + (1.0 - math.cos(value)) * (k @ k)
    return t


def _tree(robot, root: str | None, tip: str):
    links, joints = robot.link_map, robot.joint_map
    parent_joint, children = {}, defaultdict(list)
    for j in joints.values():
        if j.child in parent_joint:
            raise ValueError(
                f"link {j.child!r} is the child of joints {parent_joint[j.child].name!r} and"
                f" {j.name!r}: the URDF is not a tree; remove one of them"
            )
        parent_joint[j.child] = j
        children[j.parent].append(j)
    if root is None:
        roots = [name for name in links if name not in parent_joint]
        if len(roots) != 1:
            raise ValueError(f"the URDF has {len(roots)} root links {roots}; pass root=<link name>")
        root = roots[0]
    for what, name in (("root", root), ("tip", tip)):
        if name not in links:
            raise ValueError(
                f"{what} link {name!r} is not in the URDF; its links are {sorted(links)}"
            )
    path, link = [], tip
    while link != root:
        if link not in parent_joint:
            raise ValueError(
                f"tip link {tip!r} is not below root link {root!r} (going up from the tip"
                f" ends at {link!r}): no serial path from root to tip; pick a tip below the root"
                f" or root={link!r}"
            )
        path.append(parent_joint[link])
        link = parent_joint[link].parent
    return root, path[::-1], children


def _check_path(path, lock, root, tip):
    for j in path:
        if j.type not in MOVING + ("fixed",):
            raise ValueError(
                f"joint {j.name!r} on the chain from {root!r} to {tip!r} is {j.type!r}: a"
                " fixed-base serial chain has only revolute, continuous, prismatic and fixed"
                " joints;"
                f" start the chain below it (root={j.child!r}) or end it above it"
            )
        if j.type in MOVING and j.name not in lock and j.mimic is not None:
            raise ValueError(
                f"joint {j.name!r} mimics {j.mimic.joint!r}: coupled joints are not supported;"
                f" lock it (lock={{{j.name!r}: 0.0}})"
            )


def _cluster(start, children, stop, lock, exclude, joints_on_chain):
    """Links welded to ``start`` (fixed or locked joints, not crossing ``stop``, the next
    moving joint of the chain), with their poses in ``start``'s frame."""
    out, todo = [(start, np.eye(4))], [(start, np.eye(4))]
    while todo:
        link, pose = todo.pop()
        for j in children.get(link, ()):
            if j is stop or j.child in exclude:
                continue
            if j.type == "fixed" or j.name in lock:
                if j.type not in MOVING + ("fixed",):
                    raise ValueError(f"joint {j.name!r} is {j.type!r} and cannot be locked")
                child_pose = pose @ _origin(j.origin) @ _motion(j, lock.get(j.name, 0.0))
                out.append((j.child, child_pose))
                todo.append((j.child, child_pose))
                continue
            raise ValueError(
                f"joint {j.name!r} ({j.type}) moves link {j.child!r} off the chain"
                f" {joints_on_chain}: a serial chain cannot carry a moving branch; lock it"
                f" (lock={{{j.name!r}: 0.0}}) or drop its links (exclude=[{j.child!r}])"
            )
    return out


def _merged_inertia(robot, cluster, moving_link: str, joint: str):
    """Mass, centre of mass (3,) and inertia about it (3, 3) of a cluster, in its frame."""
    masses, coms, inertias = [], [], []
    for name, pose in cluster:
        inertial = robot.link_map[name].inertial
        if inertial is None:
            if name == moving_link:
                raise ValueError(
                    f"link {name!r} (moved by joint {joint!r}) has no <inertial>: its dynamics"
                    ' are unknown; add an <inertial> (write <mass value="0"/> and a zero'
                    " <inertia> for a massless link)"
                )
            continue  # a welded frame without mass
        t = pose @ _origin(inertial.origin)
        r = t[:3, :3]
        masses.append(float(inertial.mass))
        coms.append(t[:3, 3])
        inertias.append(r @ np.asarray(inertial.inertia, float).reshape(3, 3) @ r.T)
    m = float(sum(masses))
    c = sum(mk * ck for mk, ck in zip(masses, coms, strict=True)) / m if m > 0 else np.zeros(3)
    inertia = np.zeros((3, 3))
    for mk, ck, ik in zip(masses, coms, inertias, strict=True):
        d = ck - c
        inertia += ik + mk * (d @ d * np.eye(3) - np.outer(d, d))
    return m, c, inertia


def load_urdf(
    source: str | os.PathLike,
    tip: str,
    *,
    root: str | None = None,
    lock: Mapping[str, float] | Iterable[str] = (),
    exclude: Sequence[str] = (),
    gravity: Sequence[float] = (0.0, 0.0, -9.81),
    name: str | None = None,
) -> tuple[ChainModel, ChainParams]:
    """The serial chain from ``root`` (default: the URDF's root link) to ``tip``.

    Args:
        source: a URDF path, or the XML text itself.
        tip: the flange link; the flange frame is its frame.
        root: the chain's first link (default: the URDF's root link).
        lock: joints frozen as if fixed, {name: value} or names (value 0), e.g. a
            gripper's fingers (Pinocchio's buildReducedModel).
        exclude: links dropped with everything below them.
        gravity: ChainParams.gravity (and ChainModel.gravity) [m/s^2], root frame.
        name: the model's name (default: the URDF's robot name, else 'urdf').

    Armature is 0 (URDF has no field for it): set ``params.armature`` yourself.
    """
    robot = _parse(source)
    lock = dict(lock) if isinstance(lock, Mapping) else dict.fromkeys(lock, 0.0)
    root, path, children = _tree(robot, root, tip)
    _check_options(robot, lock, exclude, {root} | {j.child for j in path}, root, tip)
    _check_path(path, lock, root, tip)
    moving = [j for j in path if j.type in MOVING and j.name not in lock]
    if not moving:
        raise ValueError(f"no revolute, continuous or prismatic joint between {root!r} and {tip!r}")
    # The base: the links welded to the root up to the first moving joint.
    pose, frames = np.eye(4), {root: np.eye(4)}
    for j in path[: path.index(moving[0])]:
        pose = pose @ _origin(j.origin) @ _motion(j, lock.get(j.name, 0.0))
        frames[j.child] = pose
    names, placements, bodies = [j.name for j in moving], [], []
    for k, j in enumerate(moving):
        placements.append(frames[j.parent] @ _origin(j.origin))
        stop = moving[k + 1] if k + 1 < len(moving) else None
        cluster = _cluster(j.child, children, stop, lock, set(exclude), names)
        frames = dict(cluster)  # every link of body k, in its frame
        bodies.append(_merged_inertia(robot, cluster, j.child, j.name))
    flange = frames[tip]
    model = ChainModel(
        joint_types=tuple("prismatic" if j.type == "prismatic" else "revolute" for j in moving),
        axes=tuple(tuple(_axis(j)) for j in moving),
        rotations=tuple(tuple(t[:3, :3].ravel()) for t in placements),
        translations=tuple(tuple(t[:3, 3]) for t in placements),
        joint_names=tuple(names),
        link_names=tuple(j.child for j in moving),
        flange_rotation=tuple(flange[:3, :3].ravel()),
        flange_translation=tuple(flange[:3, 3]),
        gravity=tuple(gravity),
        name=name or getattr(robot.robot, "name", None) or "urdf",
    )
    m, c, inertia = (np.array(x) for x in zip(*bodies, strict=True))
    packed = inertia[:, [0, 1, 2, 0, 0, 1], [0, 1, 2, 1, 2, 2]]  # (ixx, iyy, izz, ixy, ixz, iyz)
    return model, chain_params(model, m, c, packed, None, gravity)


def _check_options(robot, lock, exclude, on_path, root, tip):
    for j in lock:
        if j not in robot.joint_map:
            raise ValueError(f"lock: joint {j!r} is not in the URDF")
    for link in exclude:
        if link not in robot.link_map or link in on_path:
            raise ValueError(
                f"exclude: link {link!r} is not in the URDF or is on the chain from {root!r} to"
                f" {tip!r}; exclude only links off the chain"
            )
