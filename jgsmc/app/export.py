"""``jgsmc export CONFIG|RUN --out FILE [--controller NAME] [--force]``: a compiled controller.

The law, its nominal model and its gains (a ``jgsmc tune`` run's tuned ones)
and the scenario's reference, serialized with ``jax.export`` for this
machine's platform as ``tau, ds = controller(t, q, dq, s)`` and ``s0 =
init(q0, dq0)`` (the file's layout and loader: ``jgsmc.exported``). The file
is written whole (a temporary file, then a rename) and never over an existing
one without ``--force``.
"""

from __future__ import annotations

from pathlib import Path

from jgsmc.config.errors import ConfigError

TUNED, RESOLVED = "config.tuned.toml", "config.resolved.toml"


def add_arguments(parser) -> None:
    parser.add_argument(
        "source", metavar="CONFIG|RUN", help="a TOML config, or a run folder (a tune run: tuned)"
    )
    parser.add_argument("--out", metavar="FILE", required=True, help="the file to write")
    parser.add_argument(
        "--controller", metavar="NAME", help="the [[controller]] (default: tuned, else the first)"
    )
    parser.add_argument("--force", action="store_true", help="replace FILE if it exists")


def run(args) -> int:
    from jgsmc import config as C
    from jgsmc.app.writes import atomic_write
    from jgsmc.config.fields import choice

    try:
        import flatbuffers  # noqa: F401 - jax.export's serialization needs it
    except ImportError:
        raise ConfigError(
            "export", "needs the flatbuffers package", "pip install 'jgsmc[export]'"
        ) from None
    cfg, default = _source(Path(args.source))
    out = Path(args.out)
    if out.is_dir():
        raise ConfigError("--out", f"{out} is a folder", "give a file name")
    if out.exists() and not args.force:
        raise ConfigError("--out", f"{out} exists", "choose another name or add --force")
    if not out.parent.is_dir():
        raise ConfigError("--out", f"folder {out.parent} does not exist", "create it first")
    names = cfg.controller_names
    label = choice(args.controller or default or names[0], "--controller", names)
    C.apply_precision(cfg)
    spec = next(s for s in C.build_controllers(cfg) if s.label == label)
    data = serialize(spec, C.build_scenario(cfg))
    atomic_write(out, data)
    print(f"{label} ({spec.law}) for {_platform()} written to {out}")
    return 0


def _source(path: Path):
    """(the config, the controller to export by default) of CONFIG or RUN."""
    from jgsmc import config as C

    if not path.is_dir():
        return C.load_config(path), None
    if (path / TUNED).is_file():
        cfg = C.load_config(path / TUNED)
        return cfg, cfg.controller_names[-1]  # tune puts the tuned one last
    if (path / RESOLVED).is_file():
        return C.load_config(path / RESOLVED), None
    raise ConfigError(str(path), "is not a jgsmc run folder (no config)", "give a config or a run")


def _platform() -> str:
    import jax

    return jax.default_backend()


def serialize(spec, scenario) -> bytes:
    """The export file's bytes for one ``ControllerSpec`` on ``scenario``'s
    nominal model and reference."""
    import jax
    import jax.numpy as jnp
    from jax.flatten_util import ravel_pytree

    from jgsmc import exported

    law, gains, nominal, ref = spec.controller, spec.gains, scenario.nominal, scenario.reference
    q0, dq0 = scenario.q0, scenario.dq0
    _, unravel = ravel_pytree(law.init(gains, nominal, 0.0, q0, dq0))

    def init(q, dq):
        return ravel_pytree(law.init(gains, nominal, 0.0, q, dq))[0].astype(q.dtype)

    def controller(t, q, dq, s):
        out = law.output(gains, unravel(s), t, q, dq, ref(t), nominal)
        return out.tau, ravel_pytree(out.dstate)[0].astype(q.dtype)

    dtype = q0.dtype
    n, m = q0.shape[0], init(q0, dq0).shape[0]
    vec = lambda k: jax.ShapeDtypeStruct((k,), dtype)  # noqa: E731
    scalar = jax.ShapeDtypeStruct((), dtype)
    blobs = {
        "controller": jax.export.export(jax.jit(controller))(scalar, vec(n), vec(n), vec(m)),
        "init": jax.export.export(jax.jit(init))(vec(n), vec(n)),
    }
    header = {
        "platform": _platform(),
        "dtype": jnp.dtype(dtype).name,
        "n": n,
        "m": m,
        "controller": spec.label,
        "law": spec.law,
        "jgsmc": _version(),
        "functions": {
            "controller": {"args": [[], [n], [n], [m]], "results": [[n], [m]]},
            "init": {"args": [[n], [n]], "results": [[m]]},
        },
    }
    return exported.write(header, {k: b.serialize() for k, b in blobs.items()})


def _version() -> str:
    from jgsmc import __version__

    return __version__
