"""The ``[plant]`` section: a planar arm's links, a user model's factory, or a 3-D
chain's source (a shipped model, a URDF, a DH table) and its actuators.

A chain's source is checked by loading it (``jgsmc.config.chains``), so a bad
file, link or joint is refused while the config is read.
"""

from __future__ import annotations

from pathlib import Path

from jgsmc.config import usercode
from jgsmc.config.chains import load_chain
from jgsmc.config.errors import ConfigError
from jgsmc.config.fields import as_list, check_keys, choice, type_name, vector
from jgsmc.config.limits import check_joints
from jgsmc.config.schema import (
    CHAIN_MODELS,
    CHAIN_PLANT_FIELDS,
    DH_KEYS,
    DH_LINK_FIELDS,
    MODELS,
    PLANT_FIELDS,
    PLANT_KEYS,
    URDF_KEYS,
    resolve_fields,
)


def plant_table(t: dict, where: str, path=None) -> dict:
    """Validate ``[plant]``; returns it resolved (defaults filled in, a URDF's path absolute)."""
    check_keys(t, PLANT_KEYS, where)
    if usercode.is_spec(t.get("model")):
        return _user_plant(t, where, path)
    model = choice(t.get("model", "two_link"), f"{where}.model", MODELS)
    if model in CHAIN_MODELS:
        return _chain_plant(t, where, model, path)
    for key in t:
        if key not in ("model",) + tuple(PLANT_FIELDS):
            raise ConfigError(
                f"{where}.{key}",
                f"is not a key of the planar model {model!r}",
                f"remove it, or use a 3-D model ({', '.join(CHAIN_MODELS)})",
            )
    if "mass" not in t:
        raise ConfigError(f"{where}.mass", "is required", "add mass = [m1, m2, ...] (kg)")
    n = len(as_list(t["mass"], f"{where}.mass"))
    check_joints(n, f"{where}.mass")
    if model == "two_link" and n != 2:
        raise ConfigError(
            f"{where}.mass",
            f"has {n} entries but model 'two_link' has 2 links",
            "give 2 masses or use model = 'planar'",
        )
    if n < 1:
        raise ConfigError(f"{where}.mass", "is empty", "give one mass per link")
    t = {k: v for k, v in t.items() if k != "model"}
    if "com" not in t and "length" in t:
        # Centres of mass at mid-link, the paper's convention (Eq. 30's 1/4 m l^2 terms).
        t["com"] = [
            0.5 * x for x in vector(t["length"], f"{where}.length", n, PLANT_FIELDS["length"])
        ]
    return {"model": model, **resolve_fields(t, PLANT_FIELDS, where, n)}


def is_chain(plant: dict) -> bool:
    """A resolved [plant] of a 3-D chain: a chain model's, or a user chain's (gears)."""
    return plant["model"] in CHAIN_MODELS or (usercode.is_spec(plant["model"]) and "gear" in plant)


def _user_plant(t: dict, where: str, path) -> dict:
    """[plant] model = "package.module:factory" (jgsmc.config.usercode): a chain's
    actuators as for the shipped chains; a planar arm's keys default to the
    factory's ArmParams."""
    from jgsmc.plants import ChainModel

    folder = usercode.folder_of(t, where, path)
    model, params = usercode.factory_result(t["model"], f"{where}.model", folder)
    if isinstance(model, ChainModel):
        return _chain_plant({**t, "path": folder}, where, t["model"], path)
    schema = {
        k: f._replace(default=usercode._plain(getattr(params, k))) for k, f in PLANT_FIELDS.items()
    }
    check_keys(t, ("model", "path") + tuple(PLANT_FIELDS), where, "a user model")
    n = len(as_list(t.get("mass", schema["mass"].default), f"{where}.mass"))
    values = resolve_fields({k: v for k, v in t.items() if k in PLANT_FIELDS}, schema, where, n)
    usercode.check_plant_shapes(model, _arm_params(values), n, t["model"], f"{where}.model")
    return {"model": t["model"], "path": folder, **values}


def _arm_params(values: dict):
    import numpy as np

    from jgsmc.plants import ArmParams

    return ArmParams(**{k: np.asarray(values[k], dtype=float) for k in ArmParams._fields})


def _chain_plant(t: dict, where: str, model: str, path) -> dict:
    """A 3-D chain's [plant]: the model's source, checked by loading it, and its actuators."""
    allowed = {"urdf": URDF_KEYS, "dh": DH_KEYS}.get(model, ())
    allowed = ("path",) if usercode.is_spec(model) else allowed
    allowed = ("model",) + allowed + tuple(CHAIN_PLANT_FIELDS)
    for key in t:
        if key not in allowed:
            raise ConfigError(
                f"{where}.{key}",
                f"is not a key of model {model!r}",
                f"allowed keys: {', '.join(allowed)}",
            )
    out: dict = {"model": model}
    if usercode.is_spec(model):
        out["path"] = t["path"]
    elif model == "urdf":
        for key in ("path", "tip"):
            if key not in t:
                raise ConfigError(
                    f"{where}.{key}", "is required for model 'urdf'", f'add {key} = "..."'
                )
        out["path"] = _string(t["path"], f"{where}.path")
        resolved = Path(out["path"]).expanduser()
        if not resolved.is_absolute() and path is not None:
            resolved = Path(path).resolve().parent / resolved
        out["path"] = str(resolved)
        out["tip"] = _string(t["tip"], f"{where}.tip")
        if "root" in t:
            out["root"] = _string(t["root"], f"{where}.root")
        lock = as_list(t.get("lock", []), f"{where}.lock")
        out["lock"] = [_string(x, f"{where}.lock") for x in lock]
    elif model == "dh":
        out["convention"] = choice(
            t.get("convention", "standard"), f"{where}.convention", ("standard", "modified")
        )
        links = t.get("links")
        check_joints(len(links) if isinstance(links, list) else 0, f"{where}.links")
        out["links"] = _dh_links(t.get("links"), f"{where}.links")
    chain_model, params = load_chain(out, where)
    n = chain_model.n
    check_joints(n, f"{where}.model")
    for key, f in CHAIN_PLANT_FIELDS.items():
        if key in t:
            out[key] = vector(t[key], f"{where}.{key}", n, f)
        elif key == "gravity":
            out[key] = [float(x) for x in chain_model.gravity]
        elif key == "armature":
            out[key] = [float(x) for x in params[3]]
        else:
            out[key] = [f.default] * n
    return out


def _string(v, where: str) -> str:
    if not isinstance(v, str) or not v:
        raise ConfigError(where, f"is {type_name(v)}, expected a non-empty string", 'write "..."')
    return v


def _dh_links(items, where: str) -> list[dict]:
    if not isinstance(items, list) or not items or not all(isinstance(x, dict) for x in items):
        raise ConfigError(
            where,
            "expected a non-empty array of tables",
            "add one [[plant.links]] table per joint (a, alpha, d, theta, mass, com, inertia)",
        )
    out = []
    for i, row in enumerate(items):
        w = f"{where}[{i}]"
        check_keys(row, ("kind",) + tuple(DH_LINK_FIELDS), w)
        kind = choice(row.get("kind", "revolute"), f"{w}.kind", ("revolute", "prismatic"))
        rest = {k: v for k, v in row.items() if k != "kind"}
        out.append({"kind": kind, **resolve_fields(rest, DH_LINK_FIELDS, w, 1)})
    return out
