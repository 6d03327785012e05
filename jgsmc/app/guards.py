"""Size guards and the run-relative divergence bound, from a config, before any work.

Sizes: ``jgsmc.rollout`` indexes its steps with int32, so Monte-Carlo and
tuning horizons past 2**31 - 1 steps are refused; ``simulate`` runs in
segments (``jgsmc.segments``) with int64 step indices in
float64 (float32 keeps int32), up to 2**53 steps, where t = k dt stays exact.
And what a run holds in memory (its step index, trajectories, sampled
scenarios, chunk results) is estimated from the config and compared with the
memory this machine has available. Either is refused in one line naming the
size and the fix, before JAX compiles anything.

Divergence: the kernel flags a state with |q| or |dq| past ``Sim.blowup``.
Its default, 1e6, lets an arm spin to 690 rad at 2e4 rad/s unflagged; the
application's bound is relative to the run instead: ``BOUND_FACTOR`` times
(1 + the largest of the reference's |position| and |velocity| and the initial
state's), 135 for the paper's arm. A state past it is far outside anything a
tracking controller does on that reference.
"""

from __future__ import annotations

import math
import os

from jgsmc.app import bounds
from jgsmc.app.errors import ConfigError

INT32_MAX = 2**31 - 1
EXACT_MAX = 2**53  # steps: past this k dt (float64) no longer names every step
BOUND_FACTOR = 100.0
# Floats per saved point of a Trajectory: t, and q, dq, q_ref, e, tau, surface per joint.
_TRAJ_FLOATS = (1, 6)


def blowup_bound(raw: dict) -> float:
    """The divergence bound of a resolved config (``Config.raw``), in rad and rad/s."""
    scn = raw["scenario"]
    ref = scn["reference"]
    if ref["kind"] == "sinusoid":
        q = max(abs(o) + abs(a) for o, a in zip(ref["offset"], ref["amplitude"], strict=True))
        dq = max(abs(a * w) for a, w in zip(ref["amplitude"], ref["frequency"], strict=True))
    else:  # quintic: positions between start and goal, peak speed 1.875 |goal - start| / T
        q = max(max(abs(s), abs(g)) for s, g in zip(ref["start"], ref["goal"], strict=True))
        span = max(abs(g - s) for s, g in zip(ref["start"], ref["goal"], strict=True))
        dq = 1.875 * span / ref["duration"]
    q = max(q, *(abs(x) for x in scn["q0"]))
    dq = max(dq, *(abs(x) for x in scn["dq0"]))
    return BOUND_FACTOR * (1.0 + max(q, dq))


def run_sim(cfg, sim=None):
    """The ``Sim`` a command runs for ``cfg``: ``sim`` (default the config's
    ``[simulation]``) with the run-relative divergence bound."""
    sim = cfg.simulation if sim is None else sim
    return sim._replace(blowup=blowup_bound(cfg.raw))


def check_steps(
    steps: float, dt: float, horizon: float, where: str, limit: int = INT32_MAX
) -> None:
    """Refuse a step count (horizon / dt, or its rounding) past ``limit``: the
    one-shot rollout's int32 step index by default; also inf, from a subnormal dt."""
    if not steps <= limit + 0.5:
        index = {INT32_MAX: "int32 step index", EXACT_MAX: "float64 time grid"}
        raise ConfigError(
            where,
            f"{horizon:g} s at dt = {dt:g} s is {steps:.3g} steps, past the rollout's "
            f"{index.get(limit, 'step limit')} ({limit:.3g} steps)",
            f"raise dt or shorten the horizon to at most {limit * dt:.4g} s",
        )


def simulate_step_limit(cfg) -> int:
    """``simulate``'s step limit: int64 indices in float64 (to 2**53), int32 in float32."""
    return EXACT_MAX if cfg.precision == "float64" else INT32_MAX


def available_memory() -> int:
    """Bytes this machine can give a run now: MemAvailable, else physical memory."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return 2**63


def check_memory(need: float, what: str, where: str, fix: str) -> None:
    """Refuse a run whose estimate ``need`` (bytes) exceeds the available memory."""
    have = available_memory()
    if need > have:
        raise ConfigError(
            where,
            f"the run needs about {human_bytes(need)} ({what}), more than the "
            f"{human_bytes(have)} this machine has available",
            fix,
        )


def human_bytes(x: float) -> str:
    if not math.isfinite(x):
        return str(x)
    for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB"):
        if abs(x) < 1024 or unit == "PiB":
            return f"{x:.3g} {unit}" if unit != "B" else f"{x:.0f} B"
        x /= 1024
    return f"{x:.3g} EiB"


def itemsize(cfg) -> int:
    return 8 if cfg.precision == "float64" else 4


def trajectory_bytes(cfg, steps: int, every: int | None, count: int = 1) -> float:
    """A saved trajectory's bytes (``count`` of them) at ``every`` steps."""
    if every is None:
        return 0.0
    a, b = _TRAJ_FLOATS
    return count * (steps // every + 1) * (a + b * cfg.n_joints) * itemsize(cfg)


def index_bytes(steps: int) -> float:
    """The one-shot rollout's int32 step index (``jnp.arange(steps)``), materialised by XLA."""
    return 4.0 * steps


def scenario_floats(cfg) -> int:
    """Leaves of one sampled ``Scenario``: nominal arm, uncertainty, reference,
    initial state, torque limit, noise key."""
    n = cfg.n_joints
    ref = cfg.raw["scenario"]["reference"]
    ref_floats = 4 * n if ref["kind"] == "sinusoid" else 2 * n + 2
    if cfg.is_chain:  # ChainParams, then ChainUncertainty (offsets, payload and its mount)
        return (11 * n + 3) + (17 * n + 23) + ref_floats + 3 * n + 2
    return (4 * n + 1) + (14 * n + 2) + ref_floats + 3 * n + 2


def check_simulate(cfg, controllers: int) -> None:
    """``jgsmc simulate``: step count, and every controller's trajectory (kept
    for the figures; about twice, for the host copies and the stacked arrays).
    It runs in segments, so no step index of the whole horizon is held."""
    sim = cfg.simulation
    limit = simulate_step_limit(cfg)
    check_steps(sim.steps, sim.dt, sim.horizon, "simulation.horizon", limit)
    flops = controllers * sim.steps * bounds.step_flops(cfg.n_joints)
    bounds.check_time_floor(flops, "simulation.horizon", f"{controllers} x {sim.steps:,} steps")
    traj = trajectory_bytes(cfg, sim.steps, sim.save.every, controllers)
    check_memory(
        2 * traj,
        f"{controllers} trajectories of {sim.steps // sim.save.every + 1:,} saved points",
        "simulation.save_every",
        "raise save_every, raise dt or shorten the horizon",
    )


def check_montecarlo(cfg, samples: int, chunk_size: int, save_every: int, controllers: int):
    """``jgsmc montecarlo``: every sampled scenario, one chunk's trajectories, and
    the decimated error and torque (float32) of every sample for the figures."""
    sim = cfg.simulation
    check_steps(sim.steps, sim.dt, sim.horizon, "simulation.horizon")
    n, saved = cfg.n_joints, sim.steps // save_every + 1
    runs = f"{samples:,} samples x {controllers} controllers x {sim.steps:,} steps"
    flops = samples * controllers * sim.steps * bounds.step_flops(n)
    bounds.check_time_floor(flops, "montecarlo.samples", runs)
    drawn = 2.0 * samples * scenario_floats(cfg) * 8
    chunk = 2 * trajectory_bytes(cfg, sim.steps, save_every, min(chunk_size, samples))
    kept = 3.0 * controllers * samples * saved * 2 * n * 4
    table = controllers * samples * 1000.0  # metrics.csv text and its columns
    need = drawn + index_bytes(sim.steps) + max(chunk, kept + table)
    check_memory(
        need,
        f"{samples:,} samples x {controllers} controllers, {saved:,} saved points each",
        "montecarlo.samples",
        "lower samples or chunk_size, or raise save_every",
    )


def check_tune(cfg, settings) -> None:
    """``jgsmc tune``: the tuning horizon's step index, the time floor of its
    steps, and the memory of its batches and the before/after trajectories."""
    check_steps(settings.steps, settings.dt, settings.horizon, "tuning.horizon")
    o, batch = settings.loop, settings.data.train_batch
    runs = f"{o.steps:,} steps of {batch} x {settings.steps:,}-step rollouts"
    flops = o.steps * batch * settings.steps * bounds.step_flops(cfg.n_joints, gradient=True)
    bounds.check_time_floor(flops, "tuning.optimizer.steps", runs)
    sim = cfg.simulation
    check_steps(sim.steps, sim.dt, sim.horizon, "simulation.horizon")
    batch = max(settings.data.train_batch, min(settings.data.test_batch, 64))
    need = (
        index_bytes(settings.steps) * 2
        + (1.0 + settings.data.test_draws) * settings.data.test_batch * scenario_floats(cfg) * 8
        + batch * 200.0 * cfg.n_joints * 8 * 8
        + 2 * trajectory_bytes(cfg, sim.steps, sim.save.every, 2)
    )
    check_memory(
        need,
        f"the tuning's batches, {settings.steps:,} steps",
        "tuning.data.test_batch",
        "lower the batches or the horizon",
    )


__all__ = [
    "BOUND_FACTOR",
    "EXACT_MAX",
    "INT32_MAX",
    "available_memory",
    "blowup_bound",
    "check_memory",
    "check_montecarlo",
    "check_simulate",
    "check_steps",
    "check_tune",
    "human_bytes",
    "run_sim",
    "simulate_step_limit",
]
