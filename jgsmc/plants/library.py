"""Shipped 3-D arm models: the Puma 560 (DH table) and the Panda and UR5 (URDFs).

Each function returns ``(ChainModel, ChainParams)``; ``ChainPlant(model)`` is
the plant.
"""

from __future__ import annotations

import math
import os
import site
import sys
import sysconfig
from pathlib import Path

from jgsmc.plants.chain import ChainModel, ChainParams
from jgsmc.plants.dh import DH, chain_from_dh, params_from_dh

# Puma 560, standard DH, SI units: the Robotics Toolbox's ``Puma560`` (P. Corke;
# roboticstoolbox.models.DH.Puma560, after mdl_puma560.m), whose kinematic and
# dynamic parameters are from B. Armstrong, O. Khatib, J. Burdick, "The explicit
# dynamic model and inertial parameters of the PUMA 560 arm", ICRA 1986, as
# reconciled in P. Corke, B. Armstrong-Helouvry, "A search for consensus among
# model parameters reported for the PUMA 560 robot", ICRA 1994.
#   (d, a, alpha, mass, com r in DH frame i, inertia (Ixx, Iyy, Izz) about the
#    centre of mass in DH frame i (products 0), motor inertia Jm, gear ratio G)
_PUMA560 = (
    (0.672, 0.0, math.pi / 2, 0.0, (0.0, 0.0, 0.0), (0.0, 0.35, 0.0), 200e-6, -62.6111),
    (0.0, 0.4318, 0.0, 17.4, (-0.3638, 0.006, 0.2275), (0.13, 0.524, 0.539), 200e-6, 107.815),
    (
        0.15005,
        0.0203,
        -math.pi / 2,
        4.8,
        (-0.0203, -0.0141, 0.070),
        (0.066, 0.086, 0.0125),
        200e-6,
        -53.7063,
    ),
    (0.4318, 0.0, math.pi / 2, 0.82, (0.0, 0.019, 0.0), (1.8e-3, 1.3e-3, 1.8e-3), 33e-6, 76.0364),
    (0.0, 0.0, -math.pi / 2, 0.34, (0.0, 0.0, 0.0), (0.3e-3, 0.4e-3, 0.3e-3), 33e-6, 71.923),
    (0.0, 0.0, 0.0, 0.09, (0.0, 0.0, 0.032), (0.15e-3, 0.15e-3, 0.04e-3), 33e-6, 76.686),
)


def puma560() -> tuple[ChainModel, ChainParams]:
    """The Unimation Puma 560 with the classic Armstrong-Khatib-Burdick parameters.

    Standard DH table and link inertias of Peter Corke's Robotics Toolbox
    (``roboticstoolbox.models.DH.Puma560``; Armstrong, Khatib, Burdick, ICRA
    1986; Corke, Armstrong-Helouvry, ICRA 1994), including its base height
    d1 = 0.672 m. Motor inertias J_m and gear ratios G give the armature
    G^2 J_m (0.78, 2.32, 0.58, 0.19, 0.17, 0.19 kg m^2), reflected to the
    joints as the toolbox's ``inertia`` does. Its motor friction (B, Tc) is
    not part of the rigid-body model. Link 1's mass is 0, as in the toolbox
    (only its inertia about the joint axis is known). Gravity -z.
    """
    rows = [DH(a=a, alpha=alpha, d=d) for d, a, alpha, *_ in _PUMA560]
    names = tuple(f"joint{i + 1}" for i in range(6))
    model = chain_from_dh(rows, "standard", joint_names=names, name="puma560")
    mass = [r[3] for r in _PUMA560]
    com = [r[4] for r in _PUMA560]
    inertia = [(*r[5], 0.0, 0.0, 0.0) for r in _PUMA560]
    armature = [r[7] ** 2 * r[6] for r in _PUMA560]
    params = params_from_dh(rows, mass, com, inertia, armature=armature)
    return model, params


def robots_dir() -> Path:
    """The ``robots`` folder of example-robot-data.

    Looked for through the package's own path helper where it has one
    (``example_robot_data.getModelPath``, older wheels), then under the install
    prefixes: ``<prefix>/share/example-robot-data/robots`` and, for the cmeel
    wheels on PyPI, ``<site-packages>/cmeel.prefix/share/example-robot-data/robots``.
    """
    candidates = _candidates()
    for c in candidates:
        robots = c if c.name == "robots" else _robots_above(c)
        if robots is not None and (robots / "panda_description").is_dir():
            return robots
    raise FileNotFoundError(
        "example-robot-data's URDFs were not found (looked in "
        + ", ".join(os.fspath(c) for c in candidates)
        + "); install them with pip install example-robot-data"
    )


def _candidates() -> list[Path]:
    candidates = []
    try:
        import example_robot_data

        model = example_robot_data.getModelPath("panda_description/urdf/panda.urdf")
        candidates.append(Path(model))
    except (ImportError, AttributeError, OSError, ValueError):
        pass
    prefixes = {sys.prefix, sys.base_prefix, sys.exec_prefix}
    sites = set(site.getsitepackages()) | {sysconfig.get_paths()["purelib"]}
    sites |= {p for p in sys.path if p.endswith("site-packages")}
    for p in sorted(prefixes):
        candidates.append(Path(p) / "share" / "example-robot-data" / "robots")
    for p in sorted(sites):
        candidates.append(Path(p) / "cmeel.prefix" / "share" / "example-robot-data" / "robots")
    return candidates


def _robots_above(path: Path) -> Path | None:
    for parent in path.parents:
        if parent.name == "robots":
            return parent
    return None


def panda(hand: bool = True) -> tuple[ChainModel, ChainParams]:
    """The Franka Emika Panda from example-robot-data's ``panda.urdf``: the 7 arm joints,
    flange ``panda_link8``.

    hand=True: the hand and both fingers (closed, finger joints locked at 0) are
    welded to link 7 and merged into its inertia, as
    ``pinocchio.buildReducedModel`` does with the finger joints locked.
    hand=False: the bare arm; everything from ``panda_hand`` on is left out.
    """
    from jgsmc.plants.urdf import load_urdf

    path = robots_dir() / "panda_description" / "urdf" / "panda.urdf"
    if hand:
        kw = dict(lock={"panda_finger_joint1": 0.0, "panda_finger_joint2": 0.0})
    else:
        kw = dict(exclude=["panda_hand"])
    return load_urdf(path, "panda_link8", name="panda" if hand else "panda_arm", **kw)


def ur5() -> tuple[ChainModel, ChainParams]:
    """The Universal Robots UR5 from example-robot-data's ``ur5_robot.urdf``: 6 joints,
    from the ``world`` link to the flange frame ``tool0``."""
    from jgsmc.plants.urdf import load_urdf

    path = robots_dir() / "ur_description" / "urdf" / "ur5_robot.urdf"
    return load_urdf(path, "tool0", name="ur5")
