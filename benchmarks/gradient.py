"""Cost of one loss-and-gradient evaluation over its forward-only cost, both modes.

    python benchmarks/gradient.py                    # B = 64 and 1024, 10 s at 1 ms
    python benchmarks/gradient.py --batches 1024 --steps 2000
    python benchmarks/gradient.py --batches 64 --kinds reverse-recompute --segment 500
    python benchmarks/gradient.py --batches 16 --steps 2500 --dt 0.002 --shared-leaves
    python benchmarks/gradient.py --config configs/tune-4link.toml --batches 32 --steps 2500 \
        --dt 0.002 --shared-leaves --kinds reverse-steps [--solver rk4] [--stages off]

The loss is configs/tune.toml's (GSMC, post-transient RMS + lambda effort, the
mean over B sampled arms), or --config's, at dt and steps given here. Each measurement runs in
its own process so that its peak resident memory (``ru_maxrss``) is its own;
XLA's own plan for the compiled program (arguments + outputs + temporaries) is
reported beside it. Times are medians of ``--repeats`` calls after one untimed
call; each gradient's calls alternate with calls of the forward loss in the
same process, and "/ forward" is the ratio of those two medians, so load from
other jobs on a shared machine hits both alike. Prints a markdown table and
writes the records as JSON (``--json``).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
KINDS = ("forward-only", "reverse-steps", "forward-mode")
# reverse-steps: a checkpoint per step (remat = 1, what the tuning configs use);
# reverse-recompute: segments of --segment steps under jax.checkpoint (default: the
# divisor of the steps nearest sqrt(steps), the least memory that recomputes each
# step once); reverse-noremat: no jax.checkpoint, memory grows with every stage of
# every step; forward-mode: jax.jacfwd, one tangent per free gain.
EXTRA = ("reverse-recompute", "reverse-noremat")
REMAT = {"reverse-recompute": None, "reverse-steps": 1, "reverse-noremat": 0}


def segment_near_sqrt(steps: int, multiple: int = 1) -> int:
    """The divisor of ``steps`` nearest sqrt(steps) that is a multiple of ``multiple``
    (ties to the smaller): stored carries and one segment's intermediates then both
    grow as sqrt(steps)."""
    fits = [k for k in range(multiple, steps + 1, multiple) if steps % k == 0]
    return min(fits, key=lambda k: (max(k * k, steps) / min(k * k, steps), k))


def measure(
    kind: str,
    batch: int,
    steps: int,
    dt: float,
    repeats: int,
    segment=None,
    shared=False,
    config: Path = ROOT / "configs" / "tune.toml",
    solver: str | None = None,
    stages: str = "config",
    sigma_weight: float | None = None,
) -> dict:
    """One kind of evaluation in this process: compile time, median time, memory."""
    import jax
    import jax.numpy as jnp

    from jgsmc import config as C
    from jgsmc.sim import Checkpoint
    from tuning.loss import make_loss
    from tuning.optimize import make_gradient
    from tuning.params import unconstrain
    from tuning.problem import varying, with_solver

    cfg = C.load_config(config)
    C.apply_precision(cfg)
    settings = C.parse_tuning(cfg)
    settings = settings._replace(
        dt=dt,
        steps=steps,
        loss=settings.loss._replace(t_window=min(settings.loss.t_window, 0.5 * dt * steps)),
    )
    if sigma_weight is not None:  # the sliding surface's penalty on or off (--sigma-weight)
        settings = settings._replace(loss=settings.loss._replace(sigma_weight=sigma_weight))
    problem = C.build_problem(cfg, settings)
    if solver:  # the config's RK4 with its stages unrolled ('rk4') or looped ('rk4-loop')
        problem = with_solver(problem, solver)
    scn = problem.sampler.sample(jax.random.key(0), batch)
    theta = jnp.asarray(unconstrain(problem.gm))
    lam = jnp.asarray(settings.loss.effort_weight)
    mask = varying(problem) if shared else None  # what jgsmc tune passes (--shared-leaves)
    task, gm, spec = problem.task, problem.gm, settings.loss
    looped = task.sim.solver.method == "rk4-loop"  # only its stages can be checkpointed
    by_stage = looped and {"config": settings.checkpoint.stages, "on": True, "off": False}[stages]
    forward = jax.jit(make_loss(task, gm, spec, varying=mask))
    if kind == "forward-only":
        fn = forward
    elif kind == "forward-mode":
        fn = _forward_mode(make_loss(task, gm, spec, varying=mask))
    else:
        segment = (segment or segment_near_sqrt(steps)) if kind == "reverse-recompute" else None
        remat = REMAT[kind] if segment is None else segment
        fn = make_gradient(task, gm, spec, Checkpoint(remat, by_stage), mask)
    args = (theta, scn, lam)
    kept = steps if kind == "reverse-noremat" else 0
    t = time.perf_counter()
    compiled = fn.lower(*args).compile()
    compile_s = time.perf_counter() - t
    mem = compiled.memory_analysis()
    plan = None
    if mem is not None:
        used = mem.argument_size_in_bytes + mem.output_size_in_bytes + mem.temp_size_in_bytes
        plan = used / 2**20
    fwd = forward.lower(*args).compile() if kind != "forward-only" else compiled
    times, fwd_times = _interleaved(compiled, fwd, args, repeats)
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KiB -> MiB on Linux
    return {
        "kind": kind,
        "shared_leaves": shared,
        "kept_steps": kept,
        "segment": segment if kind == "reverse-recompute" else None,
        "solver": problem.task.sim.solver.method,
        "stages_checkpointed": bool(by_stage) and kind.startswith("reverse"),
        "batch": batch,
        "steps": steps,
        "dt": dt,
        "compile_s": compile_s,
        "times_s": times,
        "median_s": statistics.median(times),
        "forward_times_s": fwd_times,
        "ratio": statistics.median(times) / statistics.median(fwd_times),
        "peak_rss_mib": rss,
        "xla_plan_mib": plan,
    }


def _interleaved(f, forward, args, repeats: int):
    """Times of f and of the forward loss, alternated so that other load on a shared
    machine hits both alike (each called once first, untimed)."""
    import jax

    jax.block_until_ready(f(*args))
    jax.block_until_ready(forward(*args))
    times, fwd_times = [], []
    for _ in range(repeats):
        for g, out in ((f, times), (forward, fwd_times)):
            t = time.perf_counter()
            jax.block_until_ready(g(*args))
            out.append(time.perf_counter() - t)
    return times, fwd_times


def _forward_mode(loss):
    """jitted (loss, jax.jacfwd of the loss, aux): one tangent per free gain."""
    import jax

    def with_value(theta, scenarios, lam):
        value, aux = loss(theta, scenarios, lam)
        return value, (value, aux)

    jf = jax.jacfwd(with_value, has_aux=True)

    def f(theta, scenarios, lam):
        grad, (value, aux) = jf(theta, scenarios, lam)
        return value, grad, aux

    return jax.jit(f)


def run_child(
    kind, batch, steps, dt, repeats, segment, shared, config, solver, stages, sigma_weight
) -> dict:
    cmd = (
        [
            sys.executable,
            __file__,
            "--one",
            kind,
            "--batches",
            str(batch),
            "--steps",
            str(steps),
            "--dt",
            str(dt),
            "--repeats",
            str(repeats),
        ]
        + (["--segment", str(segment)] if segment else [])
        + (["--shared-leaves"] if shared else [])
        + ["--config", str(config)]
        + (["--solver", solver] if solver else [])
        + ["--stages", stages]
        + (["--sigma-weight", str(sigma_weight)] if sigma_weight is not None else [])
    )
    out = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
    if out.returncode:
        tail = out.stderr.strip().splitlines()[-1:] or ["(no output)"]
        raise SystemExit(f"{kind}, B={batch}: the measuring process failed: {tail[0]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def table(records: list[dict]) -> str:
    lines = [
        "| B | steps | evaluation | steps kept | median [s] | / forward | compile [s] "
        "| peak RSS [MiB] | XLA plan [MiB] |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in records:
        ratio = r["ratio"]
        plan = "-" if r["xla_plan_mib"] is None else f"{r['xla_plan_mib']:.1f}"
        lines.append(
            f"| {r['batch']} | {r['steps']} | {_label(r)} | {r['kept_steps']} | "
            f"{r['median_s']:.3g} | {ratio:.2f} | {r['compile_s']:.1f} | "
            f"{r['peak_rss_mib']:.0f} | {plan} |"
        )
    return "\n".join(lines)


def _label(r: dict) -> str:
    segment = f", segments of {r['segment']}" if r.get("segment") else ""
    shared = ", shared leaves once" if r.get("shared_leaves") else ""
    solver = f", {r['solver']}" if r.get("solver", "rk4") != "rk4" else ""
    stages = ", stages checkpointed" if r.get("stages_checkpointed") else ""
    return r["kind"] + segment + shared + solver + stages


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--batches", type=int, nargs="+", default=[64, 1024])
    p.add_argument("--steps", type=int, default=10_000)
    p.add_argument("--dt", type=float, default=1e-3)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--kinds", nargs="+", choices=KINDS + EXTRA, default=list(KINDS))
    p.add_argument("--segment", type=int, help="reverse-recompute: steps per checkpointed segment")
    p.add_argument(
        "--shared-leaves",
        action="store_true",
        help="pass the leaves the sampler does not draw once, as jgsmc tune does",
    )
    p.add_argument(
        "--xla-loops",
        choices=["fused", "thunks"],
        default="fused",
        help="XLA:CPU's step loops compiled whole, as the jgsmc command runs them "
        "(jgsmc.xla_cpu), or XLA's default thunks",
    )
    p.add_argument(
        "--vector-width",
        type=int,
        default=None,
        help="with fused loops, the SIMD width [bits] LLVM prefers (default: "
        "jgsmc.xla_cpu.VECTOR_WIDTH, as the jgsmc command; 256 is XLA's default)",
    )
    p.add_argument(
        "--config",
        type=Path,
        default=ROOT / "configs" / "tune.toml",
        help="the tuning config whose loss is differentiated (default configs/tune.toml)",
    )
    p.add_argument(
        "--solver",
        choices=["rk4", "rk4-loop"],
        help="override the config's solver: RK4's stages unrolled or as a loop",
    )
    p.add_argument(
        "--stages",
        choices=["config", "on", "off"],
        default="config",
        help="reverse mode with rk4-loop: each RK4 stage checkpointed too (the config's "
        "remat_stages by default)",
    )
    p.add_argument(
        "--sigma-weight",
        type=float,
        default=None,
        help="override the config's [tuning.loss] sigma_weight (0: the loss without the "
        "sliding surface's penalty and its saved points)",
    )
    p.add_argument("--json", type=Path, help="write the records here")
    p.add_argument("--one", choices=KINDS + EXTRA, help=argparse.SUPPRESS)  # the child process
    args = p.parse_args(argv)
    if args.xla_loops == "fused" and not args.one:  # the children inherit XLA_FLAGS
        from jgsmc import xla_cpu

        xla_cpu.enable_fused_loops(vector_width=args.vector_width or xla_cpu.VECTOR_WIDTH)
    if args.one:
        one = (args.one, args.batches[0], args.steps, args.dt, args.repeats)
        rec = measure(
            *one,
            args.segment,
            args.shared_leaves,
            args.config.resolve(),
            args.solver,
            args.stages,
            args.sigma_weight,
        )
        print(json.dumps(rec))
        return 0
    records = []
    for batch in args.batches:
        for kind in args.kinds:
            records.append(
                run_child(
                    kind,
                    batch,
                    args.steps,
                    args.dt,
                    args.repeats,
                    args.segment,
                    args.shared_leaves,
                    args.config.resolve(),
                    args.solver,
                    args.stages,
                    args.sigma_weight,
                )
            )
            r = records[-1]
            print(f"B={batch} {kind}: {r['median_s']:.3g} s", file=sys.stderr, flush=True)
    header = (
        f"{time.strftime('%Y-%m-%d')}, {platform.processor() or platform.machine()}, "
        f"{_cpu_line()}, python {platform.python_version()}; {args.config.name}; "
        f"XLA_FLAGS={os.environ.get('XLA_FLAGS', '')!r}"
    )
    print(header)
    print(table(records))
    if args.json:
        args.json.write_text(json.dumps({"machine": header, "records": records}, indent=2))
    return 0


def _cpu_line() -> str:
    try:
        names = [ln.split(":", 1)[1].strip() for ln in open("/proc/cpuinfo") if "model name" in ln]
    except OSError:
        names = []
    return f"{os.cpu_count()} x {names[0] if names else 'cpu'}"


if __name__ == "__main__":
    sys.exit(main())
