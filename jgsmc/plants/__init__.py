"""Plant models: the paper's closed-form two-link arm, a general n-link planar arm, and
3-D serial chains (``chain.ChainPlant``: URDF, DH tables, the shipped models of ``library``)."""

from jgsmc.plants import planar, two_link
from jgsmc.plants.base import Plant
from jgsmc.plants.chain import ChainModel, ChainParams, ChainPlant
from jgsmc.plants.params import ArmParams, add_payload, paper_arm

TWO_LINK = Plant(
    name="two_link",
    mass_matrix=two_link.mass_matrix,
    coriolis=two_link.coriolis,
    gravity=two_link.gravity,
    bias=two_link.bias,
    potential_energy=two_link.potential_energy,
    per_scalar=True,
)

PLANAR = Plant(
    name="planar",
    mass_matrix=planar.mass_matrix,
    coriolis=planar.coriolis,
    gravity=planar.gravity,
    bias=planar.bias,
    potential_energy=planar.potential_energy,
    per_scalar=True,
)

PLANTS = {TWO_LINK.name: TWO_LINK, PLANAR.name: PLANAR}

__all__ = [
    "ArmParams",
    "ChainModel",
    "ChainParams",
    "ChainPlant",
    "PLANAR",
    "PLANTS",
    "Plant",
    "TWO_LINK",
    "add_payload",
    "paper_arm",
]
