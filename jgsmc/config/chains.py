"""A 3-D chain's model and parameters from a resolved ``[plant]``: a shipped model
(``jgsmc.plants.library``), a URDF, a DH table or a user factory.

Loaded once per source (a cache keyed by the source's fields), under JAX's x64
mode whatever the config's precision: the loaders build float64 arrays, which
``jgsmc.config.build`` casts to the config's precision. A bad file, link, joint
or row is a ``ConfigError`` naming the ``[plant]`` field.
"""

from __future__ import annotations

from jgsmc.config import usercode
from jgsmc.config.errors import ConfigError, one_line
from jgsmc.config.schema import LIBRARY_MODELS

_CHAIN_CACHE: dict = {}  # the source's fields -> (ChainModel, NumPy parameters)


def load_chain(plant: dict, where: str = "plant"):
    """(ChainModel, (mass, com, inertia, armature) as NumPy) of a resolved chain [plant]:
    loaded once per source; a bad file, link or joint is a ``ConfigError``."""
    model = plant["model"]
    key = (model, plant.get("path"), plant.get("tip"), plant.get("root"))
    key += (tuple(plant.get("lock", ())), repr(plant.get("links")), plant.get("convention"))
    if key not in _CHAIN_CACHE:
        _CHAIN_CACHE[key] = _load_uncached(plant, where)
    return _CHAIN_CACHE[key]


def _load_uncached(plant: dict, where: str):
    import jax

    if usercode.is_spec(plant["model"]):
        return _user_chain(plant, where)
    with jax.enable_x64(True):  # the loaders build float64 arrays whatever the precision
        return _load_chain_x64(plant, where)


def _user_chain(plant: dict, where: str):
    """``load_chain``'s answer for a user chain's factory, its shapes checked."""
    import numpy as np

    from jgsmc.plants.chain import ChainPlant

    model, p = usercode.factory_result(plant["model"], f"{where}.model", plant["path"])
    usercode.check_plant_shapes(ChainPlant(model), p, model.n, plant["model"], f"{where}.model")
    arrays = tuple(np.asarray(x, dtype=np.float64) for x in (p.mass, p.com, p.inertia, p.armature))
    return model, arrays


def _load_chain_x64(plant: dict, where: str):
    import numpy as np

    from jgsmc.plants import library

    model = plant["model"]
    try:
        if model in LIBRARY_MODELS:
            chain_model, p = getattr(library, model)()
        elif model == "urdf":
            from jgsmc.plants.urdf import load_urdf

            chain_model, p = load_urdf(
                plant["path"], plant["tip"], root=plant.get("root"), lock=plant.get("lock", ())
            )
        else:
            from jgsmc.plants.dh import DH, chain_from_dh, params_from_dh

            rows = [DH(r["a"], r["alpha"], r["d"], r["theta"], r["kind"]) for r in plant["links"]]
            conv = plant["convention"]
            chain_model = chain_from_dh(rows, conv)
            p = params_from_dh(
                rows,
                [r["mass"] for r in plant["links"]],
                [r["com"] for r in plant["links"]],
                [r["inertia"] for r in plant["links"]],
                convention=conv,
            )
    except FileNotFoundError as e:  # example-robot-data's URDFs not installed
        raise ConfigError(f"{where}.model", one_line(e)) from None
    except ImportError as e:  # yourdfpy missing
        raise ConfigError(f"{where}.model", one_line(e)) from None
    except ValueError as e:  # a bad path, an unknown link, an unsupported joint, a bad row
        field = {"urdf": "path" if "does not exist" in str(e) else "tip", "dh": "links"}
        raise ConfigError(f"{where}.{field.get(model, 'model')}", one_line(e)) from None
    arrays = tuple(np.asarray(x, dtype=np.float64) for x in (p.mass, p.com, p.inertia, p.armature))
    return chain_model, arrays
