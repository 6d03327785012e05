"""Monte-Carlo over a batch of scenarios: chunked ``vmap``, sharded over devices, summarised.

``simulate``/``evaluate`` take one controller and a batched ``Scenario`` (every
leaf with a leading sample axis, as ``jgsmc.distributions.sample`` makes) and
return per-sample results. They are jitted and pure, so they also run inside a
user's own ``jit`` (or under ``grad`` with respect to the gains).

Memory: ``chunk_size`` samples are in flight at a time (``lax.map`` over
chunks of ``vmap``), so the working set is bounded whatever the batch size.
Devices: the sample axis is split over ``devices`` (default: every
``jax.devices()``, several GPUs or several hosts after ``jax.distributed
.initialize()``) with ``shard_map`` on a one-axis ``Mesh``; the batch is padded
to a multiple of the device count and the padding dropped. Each sample runs
the same program whatever the split, so sharded and unsharded agree.

The summary functions are NumPy: a sample whose state diverged or whose
metrics are not finite is counted and listed, never averaged in.
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

from jgsmc.metrics import Metrics
from jgsmc.scan import Result, rollout
from jgsmc.sim import SaveAt, Sim, check_sim

AXIS = "batch"
# Metrics every law defines; the rest are NaN by design for laws without a GSMC surface.
DEFINED = (
    "rms",
    "rms_window",
    "max",
    "max_window",
    "final",
    "iae",
    "ise",
    "itae",
    "effort",
    "uk_cost",
    "peak_tau",
    "chattering",
)
HIGHER_IS_BETTER = ("sigma_in_zeta", "eq16_held", "eq16_margin")
PERCENTILES = (5, 50, 95, 99)


def batch_size(tree) -> int:
    """The leading (sample) axis length of a batched pytree."""
    return jax.tree.leaves(tree)[0].shape[0]


def batch_mesh(devices=None) -> Mesh:
    """A one-axis mesh over ``devices`` (default: every device of every process)."""
    return Mesh(np.asarray(jax.devices() if devices is None else devices), (AXIS,))


def batch_sharding(devices=None) -> NamedSharding:
    """How to place a batched pytree so each device holds its own samples."""
    return NamedSharding(batch_mesh(devices), P(AXIS))


def vmap_samples(f, scenarios, varying=None):
    """``jax.vmap(f)(scenarios)`` with the leaves that ``varying`` marks False
    passed once, unbatched (``in_axes=None``; their first sample stands for all),
    so what depends on them alone is computed once, not once per sample.

    Args:
        f: a function of one ``Scenario``.
        scenarios: a batched ``Scenario`` (every leaf with a leading sample axis).
        varying: a ``Scenario`` of booleans (``jgsmc.distributions.varying``);
            None: every leaf varies (a plain ``vmap``).

    Returns:
        ``f``'s result with a leading sample axis on every leaf.
    """
    if varying is None:
        return jax.vmap(f)(scenarios)
    leaves, treedef = jax.tree.flatten(scenarios)
    mask = treedef.flatten_up_to(varying)
    axes = treedef.unflatten([0 if m else None for m in mask])
    once = treedef.unflatten([a if m else a[0] for a, m in zip(leaves, mask, strict=True)])
    return jax.vmap(f, in_axes=(axes,))(once)


def simulate(
    plant,
    controller,
    gains,
    scenarios,
    sim: Sim,
    *,
    varying=None,
    chunk_size: int | None = None,
    devices=None,
) -> Result:
    """``rollout`` for every sample of ``scenarios``.

    Args:
        plant, controller, gains: as ``rollout``.
        scenarios: a batched ``Scenario`` (every leaf with a leading sample axis).
        sim: the ``Sim`` of every rollout.
        varying: a ``Scenario`` of booleans (``jgsmc.distributions.varying``):
            the leaves marked False are the same for every sample and are
            passed once, unbatched (their first sample stands for all), so
            what depends on them alone is computed once per step. None: all vary.
        chunk_size: samples in flight at once over all devices (None: the
            whole batch).
        devices: the devices to split the samples over (None: ``jax.devices()``).

    Returns:
        A ``Result`` whose every leaf has a leading sample axis.
    """
    devices = tuple(jax.devices() if devices is None else devices)
    check_sim(sim)
    static = sim._replace(dt=None, t_window=None, blowup=None)
    leaves, treedef = jax.tree.flatten(scenarios)
    mask = (True,) * len(leaves) if varying is None else tuple(treedef.flatten_up_to(varying))
    rows = tuple(a if m else None for a, m in zip(leaves, mask, strict=True))
    shared = tuple(None if m else a[0] for a, m in zip(leaves, mask, strict=True))
    args = (jnp.asarray(sim.dt), jnp.asarray(sim.t_window), jnp.asarray(sim.blowup))
    static_args = (plant, controller, static, chunk_size, devices, treedef)
    return _simulate(*static_args, gains, rows, shared, *args)


@partial(jax.jit, static_argnums=(0, 1, 2, 3, 4, 5))
def _simulate(
    plant,
    controller,
    static,
    chunk_size,
    devices,
    treedef,
    gains,
    rows,
    shared,
    dt,
    t_window,
    blowup,
) -> Result:
    size = next(a for a in rows if a is not None).shape[0]
    n_dev = len(devices)
    pad = -size % n_dev
    per_device = (size + pad) // n_dev
    batch = None if chunk_size is None else max(1, -(-chunk_size // n_dev))
    batch = None if batch is not None and batch >= per_device else batch

    def run(rows, shared, gains, dt, t_window, blowup):
        sim = static._replace(dt=dt, t_window=t_window, blowup=blowup)

        def one(row):
            leaves = [s if r is None else r for r, s in zip(row, shared, strict=True)]
            return rollout(plant, controller, gains, treedef.unflatten(leaves), sim)

        return jax.vmap(one)(rows) if batch is None else jax.lax.map(one, rows, batch_size=batch)

    if n_dev > 1:
        # check_vma=False: the rollout's scan starts from constants (zeros) that
        # become per-sample values; the replication checker would reject that carry.
        run = jax.shard_map(
            run,
            mesh=batch_mesh(devices),
            in_specs=(P(AXIS), P(), P(), P(), P(), P()),
            out_specs=P(AXIS),
            check_vma=False,
        )
    # Padding repeats sample 0: a real arm, so the padded rows cannot fail or cost more.
    padded = tuple(
        None if a is None else jnp.concatenate([a, jnp.repeat(a[:1], pad, axis=0)]) for a in rows
    )
    out = run(padded, shared, gains, dt, t_window, blowup)
    return jax.tree.map(lambda a: a[:size], out)


def evaluate(plant, controller, gains, scenarios, sim: Sim, **options) -> Metrics:
    """Per-sample ``Metrics`` (leading sample axis); ``sim`` without a trajectory;
    options as ``simulate``."""
    sim = sim._replace(save=SaveAt(None))
    return simulate(plant, controller, gains, scenarios, sim, **options).metrics


def sample_and_evaluate(
    plant, controller, gains, sampler, key, n: int, sim: Sim, **options
) -> Metrics:
    """``evaluate`` on ``n`` samples drawn from a ``jgsmc.distributions.Sampler`` with
    ``key``; inside a user's ``jit`` (n static) the key may be traced."""
    return evaluate(plant, controller, gains, sampler.sample(key, n), sim, **options)


# ---------------------------------------------------------------------------
# Summaries (NumPy, outside jit)


def metric_columns(metrics: Metrics) -> dict[str, np.ndarray]:
    """Flat columns, one value per sample: 'rms_j1', 'rms_j2', ..., 'effort', 'diverged'."""
    cols = {}
    for name, value in metrics._asdict().items():
        v = np.asarray(value)
        if v.ndim == 1:
            cols[name] = v
        else:
            cols.update({f"{name}_j{j + 1}": v[:, j] for j in range(v.shape[1])})
    return cols


def base_name(column: str) -> str:
    """'rms_window_j2' -> 'rms_window'."""
    head, _, tail = column.rpartition("_j")
    return head if head and tail.isdigit() else column


def bad_samples(cols: dict[str, np.ndarray]) -> np.ndarray:
    """True where the state diverged or a metric every law defines is not finite."""
    bad = np.asarray(cols["diverged"], bool).copy()
    for name, v in cols.items():
        if base_name(name) in DEFINED:
            bad |= ~np.isfinite(v)
    return bad


def statistics(x: np.ndarray, bad: np.ndarray, higher_is_better: bool = False) -> dict:
    """mean, std, percentiles and the worst value over the good, finite samples."""
    ok = ~bad & np.isfinite(x)
    out = {"n": int(ok.sum())}
    if not ok.any():
        keys = ("mean", "std", *(f"p{p}" for p in PERCENTILES), "worst", "worst_sample")
        return out | dict.fromkeys(keys)
    good = x[ok].astype(np.float64)
    pct = np.percentile(good, PERCENTILES)
    idx = np.flatnonzero(ok)
    worst = idx[np.argmin(good) if higher_is_better else np.argmax(good)]
    out |= {"mean": float(good.mean()), "std": float(good.std(ddof=1)) if good.size > 1 else 0.0}
    out |= {f"p{p}": float(v) for p, v in zip(PERCENTILES, pct, strict=True)}
    return out | {"worst": float(x[worst]), "worst_sample": int(worst)}


def exceedance(cols: dict[str, np.ndarray], bad: np.ndarray, metric: str, value: float) -> dict:
    """P(metric beyond ``value``): above it, or below it for HIGHER_IS_BETTER metrics.

    ``metric`` is a column ('max_window_j1') or a per-joint metric ('max_window',
    beyond on any joint). A bad sample counts as beyond (``p_exceed``);
    ``p_exceed_finite`` is over the good samples only.
    """
    names = [c for c in cols if c == metric or base_name(c) == metric]
    x = np.stack([cols[c] for c in names], axis=1)
    below = base_name(names[0]) in HIGHER_IS_BETTER
    beyond = np.any(x < value if below else x > value, axis=1) & ~bad
    n, n_good = bad.size, int((~bad).sum())
    return {
        "metric": metric,
        "value": value,
        "direction": "below" if below else "above",
        "count": int(beyond.sum()),
        "bad": int(bad.sum()),
        "p_exceed": float((beyond.sum() + bad.sum()) / n),
        "p_exceed_finite": float(beyond.sum() / n_good) if n_good else None,
    }


def summarize(
    cols: dict[str, np.ndarray],
    params: dict[str, np.ndarray],
    tolerances=(),
    max_listed: int = 1000,
) -> dict:
    """Statistics per metric (with the worst sample's parameters), tolerance
    exceedance, and the bad samples listed with their parameters.

    cols: ``metric_columns`` (plus 'diverged_time' if wanted); params: sampled
    parameters, one row per sample; tolerances: (metric, value) pairs.
    """
    bad = bad_samples(cols)

    def row(i: int) -> dict:
        return {k: np.asarray(v[i]).tolist() for k, v in params.items()}

    metrics = {}
    for name, x in cols.items():
        if name in ("diverged", "diverged_time"):
            continue
        s = statistics(x, bad, base_name(name) in HIGHER_IS_BETTER)
        if s.get("worst_sample") is not None:
            s["worst_params"] = row(s["worst_sample"])
        metrics[name] = s
    listed = [
        {
            "sample": int(i),
            "diverged": bool(cols["diverged"][i]),
            "diverged_time": _float(cols.get("diverged_time"), i),
            "params": row(i),
        }
        for i in np.flatnonzero(bad)[:max_listed]
    ]
    return {
        "samples": int(bad.size),
        "good": int((~bad).sum()),
        "bad": int(bad.sum()),
        "bad_samples": listed,
        "metrics": metrics,
        "tolerances": [exceedance(cols, bad, m, v) for m, v in tolerances],
    }


def paired_wins(cols: dict[str, dict], bad: dict[str, np.ndarray], column: str) -> dict:
    """For controllers run on the same samples: P(a better than b) on ``column``
    over the samples good for both, for every ordered pair 'a vs b'."""
    higher = base_name(column) in HIGHER_IS_BETTER
    out = {}
    for a in cols:
        for b in cols:
            if a == b:
                continue
            ok = ~bad[a] & ~bad[b]
            xa, xb = cols[a][column][ok], cols[b][column][ok]
            wins = xa > xb if higher else xa < xb
            out[f"{a} vs {b}"] = float(wins.mean()) if ok.any() else None
    return out


def _float(col, i):
    return None if col is None else float(col[i])


__all__ = [
    "batch_mesh",
    "batch_sharding",
    "batch_size",
    "bad_samples",
    "evaluate",
    "exceedance",
    "metric_columns",
    "paired_wins",
    "sample_and_evaluate",
    "simulate",
    "statistics",
    "summarize",
    "vmap_samples",
]
