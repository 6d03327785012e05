"""Size guards of each command, from a config, before any work.

Steps: ``jgsmc.rollout`` indexes its steps with int32, so Monte-Carlo and
tuning horizons past 2**31 - 1 steps are refused; ``simulate`` runs in
segments (``jgsmc.segments``) with int64 step indices in
float64 (float32 keeps int32), up to 2**53 steps, where t = k dt stays exact
(``jgsmc.config.limits.check_steps``). And what a run holds in memory (its step
index, trajectories, sampled scenarios, chunk results) is estimated from the
config and compared with the memory this machine has available. Either is
refused in one line naming the size and the fix, before JAX compiles anything.
"""

from __future__ import annotations

import math
import os

from jgsmc.app import bounds
from jgsmc.config.errors import ConfigError
from jgsmc.config.limits import EXACT_MAX, INT32_MAX, check_steps

# Floats per saved point of a Trajectory: t, and q, dq, q_ref, e, tau, surface per joint.
_TRAJ_FLOATS = (1, 6)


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
    ref = cfg.scenario["reference"]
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
    "available_memory",
    "check_memory",
    "check_montecarlo",
    "check_simulate",
    "check_tune",
    "human_bytes",
    "simulate_step_limit",
]
