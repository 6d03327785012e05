"""Monte-Carlo throughput: jgsmc against what a user would write instead (benchmarks/peers.py).

    python benchmarks/montecarlo.py [--repeats 3] [--quick] [--write-docs]

The paper scenario (Section 4.1 uncertainty), GSMC with the paper's gains, RK4
at dt = 1 ms, the same arm for every sample. Throughput is sample-steps per
second of wall time (median of --repeats after a warm-up call), for
B = 1, 100, 1 000 and 10 000 samples. Every measurement runs in its own
subprocess, in this one run: jgsmc in float64 and float32, on one CPU device
and sharded over 2 forced host devices (XLA_FLAGS=--xla_force_host_platform_
device_count=2, one per core); the numba, NumPy and solve_ivp peers. First each
peer is checked against jgsmc's trajectories (float64, 1 s, sampled arms).
jgsmc also runs a second way, as ``jgsmc montecarlo`` runs a study: the
leaves every sample shares (nominal model, reference, gains, torque limit)
passed once, unbatched (``evaluate(..., varying=mask)``), the same split of
per-sample and shared inputs the numba peer gets. On the CPU every jgsmc row
evaluates at most CHUNK (1 000) samples per device at once (``chunk_size``),
as ``jgsmc montecarlo`` evaluates a study chunk by chunk. Every jgsmc row runs XLA:CPU's
step loops fused, as the ``jgsmc`` command does (jgsmc.xla_cpu), except one
float64 row on XLA's default thunks, for reference.
Also: single-rollout latency, compile time and peak memory (ru_maxrss of the
B = 10 000 subprocess). Every CPU row runs with JAX_PLATFORMS=cpu. Where
JAX finds a GPU (or another accelerator), the same run adds its rows: float32
and float64 for B = 1 000 up to 1 000 000 (--accelerator none skips them).
--write-docs replaces the Monte-Carlo section of docs/performance.md.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import resource
import statistics
import subprocess
import sys
import time
from functools import partial
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DT = 1e-3
FULL = 10_000  # steps: the paper's 10 s
# (B, steps timed): the big batches time fewer steps (throughput per step is constant).
CASES = [(1, FULL), (100, FULL), (1000, 2000), (10_000, 1000)]
QUICK = [(1, 1000), (100, 1000), (1000, 200), (10_000, 50)]
NUMPY_STEPS = {1: 1000, 100: 1000, 1000: 200, 10_000: 50}  # NumPy is slow: extrapolated
ACCEL = [(1000, 2000), (10_000, 1000), (100_000, 500), (1_000_000, 200)]
ACCEL_QUICK = [(1000, 100), (10_000, 50)]
# Samples per device in flight at once (``evaluate(chunk_size=...)``): a batch's
# working set stays in cache; ``jgsmc montecarlo`` holds at most its chunk_size
# (default 500) samples at once anyway.
CHUNK = 1000
ACCEL_TARGET = 100e6  # sample-steps/s in float32 (issue 3)
# The jgsmc columns: every leaf batched, shared leaves once (on 1 and 2 devices),
# and two float64 peers: 256-bit vectors (XLA's default width) and XLA's thunks.
LABELS = {
    "jax64": "jgsmc f64",
    "jax32": "jgsmc f32",
    "jax64s": "jgsmc f64, shared",
    "jax32s": "jgsmc f32, shared",
    "jax64x2": "jgsmc f64, shared, 2 dev",
    "jax32x2": "jgsmc f32, shared, 2 dev",
    "jax64w": "jgsmc f64, shared, 256-bit",
    "jax64t": "jgsmc f64, thunks",
}
JAX_ROWS = tuple(LABELS)
BEGIN, END = "<!-- montecarlo-benchmark:begin -->", "<!-- montecarlo-benchmark:end -->"


# ---------------------------------------------------------------------------
# Workers (each in its own process)


def _scenarios(batch: int, dtype_name: str):
    import jax
    import jax.numpy as jnp

    import jgsmc as J

    dtype = jnp.dtype(dtype_name)
    cast = lambda a: a.astype(dtype) if jnp.issubdtype(a.dtype, jnp.floating) else a  # noqa: E731
    scn = jax.tree.map(cast, J.paper_scenario())
    gains = jax.tree.map(cast, J.paper_gsmc_gains())
    batched = jax.tree.map(lambda a: jnp.broadcast_to(a, (batch,) + a.shape), scn)
    return scn, batched, gains


def _timed(fn, repeats: int) -> dict:
    """Warm-up call, then the median and min of ``repeats`` wall times (and CPU time)."""
    fn()
    walls, cpus = [], []
    for _ in range(repeats):
        t, c = time.perf_counter(), time.process_time()
        fn()
        walls.append(time.perf_counter() - t)
        cpus.append(time.process_time() - c)
    return {"wall": statistics.median(walls), "min": min(walls), "cpu": statistics.median(cpus)}


def worker_jax(precision: str, cases, repeats: int, shared: bool = False) -> list[dict]:
    import jax

    jax.config.update("jax_enable_x64", precision == "float64")
    import jgsmc as J

    out = []
    for batch, steps in cases:
        scn, batched, gains = _scenarios(batch, precision)
        if batch == 1:  # single-rollout latency: rollout itself, no vmap
            sim = J.Sim(dt=DT, steps=steps, save=J.SaveAt(None))
            one = jax.jit(lambda g, s, sim=sim: J.rollout(J.TWO_LINK, J.GSMC(), g, s, sim))
            t0 = time.perf_counter()
            lowered = one.lower(gains, scn)
            t1 = time.perf_counter()
            compiled = lowered.compile()
            t2 = time.perf_counter()
            run = partial(_call_compiled, compiled, gains, scn)
            row = _timed(run, repeats) | {"trace_s": t1 - t0, "compile_s": t2 - t1}
        else:
            run = partial(_evaluate, gains, batched, steps, _peer_split(scn) if shared else None)
            t0 = time.perf_counter()
            run()
            row = {"first_call_s": time.perf_counter() - t0} | _timed(run, repeats)
        out.append(row | {"B": batch, "steps": steps, "devices": len(jax.devices())})
    return out


def _call_compiled(compiled, gains, scn):
    import jax

    return jax.block_until_ready(compiled(gains, scn))


def _evaluate(gains, batched, steps, varying=None):
    import jax

    import jgsmc as J
    from jgsmc import montecarlo as mc

    sim = J.Sim(dt=DT, steps=steps)
    cpu = jax.default_backend() == "cpu"  # an accelerator takes the whole batch
    chunk = CHUNK * len(jax.devices()) if cpu else None
    return jax.block_until_ready(
        mc.evaluate(J.TWO_LINK, J.GSMC(), gains, batched, sim, varying=varying, chunk_size=chunk)
    )


def _peer_split(scn):
    """The ``varying`` mask of the numba peer's inputs (peers.parameters): the
    true arm's uncertainty and the initial state per sample, the rest shared."""
    import jax

    mask = jax.tree.map(lambda _: False, scn)
    every = jax.tree.map(lambda _: True, scn.uncertainty)
    return mask._replace(uncertainty=every, q0=True, dq0=True)


def worker_numba(cases, repeats: int) -> list[dict]:
    import numba
    import peers  # benchmarks/peers.py: this script's folder is on sys.path

    t0 = time.perf_counter()
    kernel = peers.numba_rk4_kernel()
    true, shared, x0 = _peer_inputs(1)
    peers.numba_rk4(kernel, true, shared, x0, DT, 1)
    compile_s = time.perf_counter() - t0
    out = []
    for batch, steps in cases:
        true, shared, x0 = _peer_inputs(batch)
        row = _timed(partial(peers.numba_rk4, kernel, true, shared, x0, DT, steps), repeats)
        out.append(
            row
            | {
                "B": batch,
                "steps": steps,
                "threads": numba.get_num_threads(),
                "compile_s": compile_s,
            }
        )
    return out


def worker_numpy(cases, repeats: int) -> list[dict]:
    import peers  # benchmarks/peers.py: this script's folder is on sys.path

    out = []
    for batch, _ in cases:
        steps = NUMPY_STEPS[batch]
        true, shared, x0 = _peer_inputs(batch)
        run = partial(peers.numpy_rk4, true, shared, x0, DT, steps)
        row = _timed(run, max(1, repeats // 2))
        out.append(row | {"B": batch, "steps": steps})
    return out


def worker_scipy(samples: int, horizon: float) -> list[dict]:
    """solve_ivp per sample; sample-steps counted as equivalent 1 ms steps."""
    import peers  # benchmarks/peers.py: this script's folder is on sys.path

    true, shared, x0 = _peer_inputs(samples)
    out = []
    for method, rtol, atol in (("RK45", 1e-6, 1e-9), ("DOP853", 1e-10, 1e-12)):
        t = time.perf_counter()
        nfev = sum(
            peers.solve_ivp_rollout(
                true[i], shared, x0[i], horizon, rtol=rtol, atol=atol, method=method
            )[1]
            for i in range(samples)
        )
        wall = time.perf_counter() - t
        out.append(
            {
                "method": method,
                "rtol": rtol,
                "samples": samples,
                "horizon": horizon,
                "wall": wall,
                "nfev": nfev,
                "equivalent_steps": samples * round(horizon / DT),
            }
        )
    return out


def _peer_inputs(batch: int):
    import jax

    jax.config.update("jax_enable_x64", True)
    import peers  # benchmarks/peers.py: this script's folder is on sys.path

    _, batched, gains = _scenarios(batch, "float64")
    return peers.parameters(jax.device_get(batched), jax.device_get(gains))


def worker_check() -> dict:
    """max |dq| of each peer against jgsmc over 1 s, float64, on 4 sampled (hard) arms."""
    import jax
    import numpy as np

    jax.config.update("jax_enable_x64", True)
    import peers

    import jgsmc as J
    from jgsmc import montecarlo as mc
    from jgsmc.config.distributions import parse_distributions

    dists = {
        "mass_offset": {"dist": "uniform", "low": -0.3, "high": 0.3},
        "payload": {"dist": "uniform", "low": 0.0, "high": 0.5},
        "viscous": {"dist": "uniform", "low": 0.0, "high": 0.5},
        "coulomb": {"dist": "uniform", "low": 0.0, "high": 0.5},
        "dist_phase": {"dist": "uniform", "low": 0.0, "high": 6.28},
        "q0": {"dist": "normal", "std": 0.03},
    }
    scn = parse_distributions(dists, J.paper_scenario(), "distributions").sample(
        jax.random.key(0), 4
    )
    gains, steps = J.paper_gsmc_gains(), 1000
    res = mc.simulate(J.TWO_LINK, J.GSMC(), gains, scn, J.Sim(dt=DT, steps=steps, save=J.SaveAt(1)))
    ours = np.asarray(res.traj.q)[:, :steps]  # (B, steps, 2), step-start values
    true, shared, x0 = peers.parameters(jax.device_get(scn), jax.device_get(gains))
    _, q_np = peers.numpy_rk4(true, shared, x0, DT, steps, save=True)
    _, q_nb = peers.numba_rk4(peers.numba_rk4_kernel(), true, shared, x0, DT, steps, save=True)
    t_eval = np.arange(steps) * DT
    ivp = max(
        float(
            np.abs(
                peers.solve_ivp_rollout(
                    true[i],
                    shared,
                    x0[i],
                    1.0,
                    t_eval=t_eval,
                    rtol=1e-11,
                    atol=1e-12,
                    method="DOP853",
                )[0][:2].T
                - ours[i]
            ).max()
        )
        for i in range(len(true))
    )
    return {
        "numpy": float(np.abs(np.swapaxes(q_np, 0, 1) - ours).max()),
        "numba": float(np.abs(np.swapaxes(q_nb, 0, 1) - ours).max()),
        "solve_ivp": ivp,
    }


def worker(args) -> None:
    cases = json.loads(args.cases) if args.cases else CASES
    if args.worker == "jax":
        result = worker_jax(args.precision, cases, args.repeats, args.shared)
    elif args.worker == "numba":
        result = worker_numba(cases, args.repeats)
    elif args.worker == "numpy":
        result = worker_numpy(cases, args.repeats)
    elif args.worker == "scipy":
        result = worker_scipy(2, 10.0)
    else:
        result = worker_check()
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print("RESULT " + json.dumps({"result": result, "peak_mb": peak_mb}))


# ---------------------------------------------------------------------------
# The orchestrator


def spawn(
    kind: str,
    *,
    precision="float64",
    cases=None,
    repeats=3,
    devices=1,
    backend: str | None = "cpu",
    shared=False,
    loops="fused",
) -> dict:
    """Run one worker in a fresh process. backend: JAX_PLATFORMS for it; None
    leaves JAX its default (the accelerator), since a JAX platform name such
    as 'gpu' is not always a valid JAX_PLATFORMS value. loops: 'fused' runs
    XLA:CPU's step loops compiled whole with 512-bit vectors, as the jgsmc
    command does (jgsmc.xla_cpu); 'fused-256' the same at XLA's default vector
    width; 'thunks' is XLA's default, a kernel launch per op."""
    from jgsmc import xla_cpu

    env = dict(os.environ)
    env.pop("XLA_FLAGS", None)
    env.pop("JAX_PLATFORMS", None)
    if backend is not None:
        env["JAX_PLATFORMS"] = backend
    flags = f"--xla_force_host_platform_device_count={devices}" if devices > 1 else ""
    if loops in ("fused", "fused-256"):
        flags = xla_cpu.with_fused_loops(
            flags, vector_width=None if loops == "fused-256" else xla_cpu.VECTOR_WIDTH
        )
    if flags:
        env["XLA_FLAGS"] = flags
    cmd = [
        sys.executable,
        __file__,
        "--worker",
        kind,
        "--precision",
        precision,
        "--repeats",
        str(repeats),
    ]
    cmd += ["--cases", json.dumps(cases)] if cases else []
    cmd += ["--shared"] if shared else []
    where = backend or "default backend"
    print(
        f"  {kind} {precision} {where} devices={devices} loops={loops} ...",
        file=sys.stderr,
        flush=True,
    )
    out = subprocess.run(cmd, env=env, capture_output=True, text=True, check=False)
    line = next((ln for ln in out.stdout.splitlines() if ln.startswith("RESULT ")), None)
    if out.returncode or line is None:
        raise RuntimeError(f"{kind} failed:\n{out.stderr[-3000:]}")
    return json.loads(line.removeprefix("RESULT "))


def accelerator() -> str | None:
    """'platform|device kind' of JAX's default device when it is not the CPU
    (e.g. 'gpu|NVIDIA H100'), asked in a subprocess so that this process never
    claims the device's memory; None on a CPU-only machine."""
    env = {k: v for k, v in os.environ.items() if k != "JAX_PLATFORMS"}
    code = "import jax; d = jax.devices()[0]; print(d.platform, '|', d.device_kind)"
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    if out.returncode or not out.stdout.strip():
        return None
    backend, kind = (x.strip() for x in out.stdout.strip().splitlines()[-1].split("|", 1))
    return None if backend == "cpu" else f"{backend}|{kind}"


def measure_accelerator(accel: str, cases, repeats: int) -> dict:
    """float32 and float64 rows on the default (accelerator) backend. A failure
    is recorded, not raised, so that it cannot cost the CPU rows of the run."""
    out = {"device": accel.split("|", 1)[1]}
    for key, precision in (("f32", "float32"), ("f64", "float64")):
        try:
            out[key] = spawn(
                "jax", precision=precision, cases=cases, repeats=repeats, backend=None
            )["result"]
        except RuntimeError as e:
            out[key] = []
            out.setdefault("errors", []).append(f"{precision}: {str(e).splitlines()[-1]}")
    return out


def accelerator_table(a: dict) -> list[str]:
    f64 = {r["B"]: r for r in a["f64"]}
    lines = [
        "",
        f"Accelerator ({a['device']}), M sample-steps/s (wall, median; target "
        f"{ACCEL_TARGET / 1e6:.0f} M in float32):",
        "",
        "| B | steps timed | jgsmc f32 | jgsmc f64 | f32 / target |",
        "|---|---|---|---|---|",
    ]
    f32 = {r["B"]: r for r in a["f32"]}
    for b in sorted(set(f32) | set(f64)):
        r = f32.get(b) or f64[b]
        cell32 = _msps(f32[b]) if b in f32 else "-"
        cell64 = _msps(f64[b]) if b in f64 else "-"
        ratio = f"{rate(f32[b]) / ACCEL_TARGET:.2f}" if b in f32 else "-"
        lines.append(f"| {b} | {r['steps']} | {cell32} | {cell64} | {ratio} |")
    lines += [f"Failed: {e}" for e in a.get("errors", [])]
    return lines


def measure(cases, repeats: int) -> dict:
    big = [c for c in cases if c[0] == 10_000]
    s64 = {"kind": "jax", "precision": "float64", "cases": cases[1:], "repeats": repeats}
    s64["shared"] = True
    s32 = s64 | {"precision": "float32"}
    return {
        "check": spawn("check")["result"],
        "jax64": spawn("jax", precision="float64", cases=cases, repeats=repeats)["result"],
        "jax32": spawn("jax", precision="float32", cases=cases, repeats=repeats)["result"],
        "jax64s": spawn(**s64)["result"],
        "jax32s": spawn(**s32)["result"],
        "jax64x2": spawn(**s64, devices=2)["result"],
        "jax32x2": spawn(**s32, devices=2)["result"],
        "jax64w": spawn(**s64, loops="fused-256")["result"],
        "jax64t": spawn("jax", precision="float64", cases=cases, repeats=repeats, loops="thunks")[
            "result"
        ],
        "mem64": spawn("jax", precision="float64", cases=big, repeats=1)["peak_mb"],
        "mem32": spawn("jax", precision="float32", cases=big, repeats=1)["peak_mb"],
        "mem_base": spawn("jax", precision="float64", cases=[[100, 10]], repeats=1)["peak_mb"],
        "numba": spawn("numba", cases=cases, repeats=repeats)["result"],
        "numpy": spawn("numpy", cases=cases, repeats=repeats)["result"],
        "scipy": spawn("scipy")["result"],
    }


def rate(row: dict) -> float:
    return row["B"] * row["steps"] / row["wall"]


def table(m: dict) -> str:
    """The markdown report: checks, throughput, ratios, latency, compile, memory."""
    by = {k: {r["B"]: r for r in m[k]} for k in JAX_ROWS + ("numba", "numpy") if k in m}
    lines = [
        "Peer check, max |q_peer - q_jgsmc| over 1 s (float64, 4 sampled arms): "
        f"NumPy {m['check']['numpy']:.1e} rad, numba {m['check']['numba']:.1e} rad "
        f"(< 1e-9 required), solve_ivp DOP853 rtol 1e-11 {m['check']['solve_ivp']:.1e} rad "
        "(< 1e-7 required).",
        "",
        "| B | steps timed | " + " | ".join(LABELS[k] for k in JAX_ROWS) + " "
        "| numba f64 (2 thr) | NumPy f64 | f64 / numba | f32 / numba |",
        "|---|---|" + "---|" * (len(JAX_ROWS) + 4),
    ]
    for b in sorted(by["jax64"]):
        best64 = max(rate(by[k][b]) for k in JAX_ROWS if "64" in k and b in by.get(k, {}))
        best32 = max(rate(by[k][b]) for k in JAX_ROWS if "32" in k and b in by.get(k, {}))
        nb = rate(by["numba"][b])
        cells = [
            _msps(by[k][b]) if b in by.get(k, {}) else "-" for k in JAX_ROWS + ("numba", "numpy")
        ]
        lines.append(
            f"| {b} | {by['jax64'][b]['steps']} | "
            + " | ".join(cells)
            + f" | {best64 / nb:.2f} | {best32 / nb:.2f} |"
        )
    lines += [
        "",
        "Throughput in M sample-steps/s (wall, median). 'shared': the leaves every "
        "sample shares passed once (as `jgsmc montecarlo` passes them; the peer's split). "
        "Every jgsmc column but 'thunks' runs XLA:CPU's loops fused with 512-bit vectors, "
        "as the jgsmc command does (jgsmc.xla_cpu); '256-bit' is the same at XLA's default "
        "vector width, 'thunks' XLA's default loops. "
        "Ratios use the best jgsmc column of that precision; NumPy timed over "
        + ", ".join(f"{s} steps at B = {b}" for b, s in NUMPY_STEPS.items())
        + ".",
    ]
    lines += ["", *efficiency(by), ""]
    for s in m["scipy"]:
        lines.append(
            f"solve_ivp {s['method']} rtol {s['rtol']:g}: {s['samples']} samples x "
            f"{s['horizon']:g} s in {s['wall']:.2f} s = "
            f"{s['equivalent_steps'] / s['wall'] / 1e6:.4f} M equivalent 1 ms "
            f"sample-steps/s ({s['nfev']} evaluations), per sample."
        )
    one64, one_nb = by["jax64"][1], by["numba"][1]
    lines += [
        "",
        f"Single rollout (B = 1, {one64['steps']} steps, float64): jgsmc "
        f"{one64['wall'] * 1e3:.1f} ms, numba {one_nb['wall'] * 1e3:.1f} ms "
        f"(ratio {one64['wall'] / one_nb['wall']:.2f}; target <= 4). Compile: trace "
        f"{one64['trace_s']:.2f} s + XLA {one64['compile_s']:.2f} s float64, "
        f"{by['jax32'][1]['trace_s']:.2f} + {by['jax32'][1]['compile_s']:.2f} s float32 "
        f"(target < 5 s); numba {one_nb['compile_s']:.1f} s.",
        f"Peak memory (ru_maxrss of the whole process) evaluating B = 10 000: "
        f"{m['mem64']:.0f} MB float64, {m['mem32']:.0f} MB float32 (target < 2 GB); "
        f"the same process at B = 100 x 10 steps: {m['mem_base']:.0f} MB.",
    ]
    if m.get("accelerator"):
        lines += accelerator_table(m["accelerator"])
    else:
        lines += ["", "No accelerator in this run: no GPU rows."]
    return "\n".join(lines) + "\n"


def efficiency(by: dict) -> list[str]:
    """Sample-steps per CPU-second (process CPU time, all threads): on a loaded
    machine wall time measures the scheduler as much as the code; this does not."""
    keys = JAX_ROWS + ("numba", "numpy")
    lines = [
        "Efficiency, M sample-steps per CPU-second (all threads) and, in brackets, the "
        "cores each got on average (CPU / wall time):",
        "",
        "| B | " + " | ".join(LABELS[k] for k in JAX_ROWS) + " | numba f64 "
        "| NumPy f64 | f64 / numba | f32 / numba |",
        "|---|" + "---|" * (len(JAX_ROWS) + 4),
    ]
    for b in sorted(by["jax64"]):
        eff = {
            k: by[k][b]["B"] * by[k][b]["steps"] / by[k][b]["cpu"]
            for k in keys
            if b in by.get(k, {})
        }
        cells = [
            f"{eff[k] / 1e6:.3f} ({by[k][b]['cpu'] / by[k][b]['wall']:.2f})" if k in eff else "-"
            for k in keys
        ]
        r64 = max(eff[k] for k in JAX_ROWS if "64" in k and k in eff) / eff["numba"]
        r32 = max(eff[k] for k in JAX_ROWS if "32" in k and k in eff) / eff["numba"]
        lines.append(f"| {b} | " + " | ".join(cells) + f" | {r64:.2f} | {r32:.2f} |")
    return lines


def _msps(row: dict) -> str:
    return f"{rate(row) / 1e6:.3f}"


def machine() -> str:
    model = ""
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True).stdout
        model = re.search(r"Model name:\s*(.+)", out).group(1).strip()
    except (OSError, AttributeError):
        model = platform.processor()
    import jax

    return (
        f"{model}, {os.cpu_count()} cores, Python {platform.python_version()}, "
        f"jax {jax.__version__}"
    )


def write_docs(report: str, command: str) -> None:
    path = ROOT / "docs" / "performance.md"
    text = path.read_text() if path.exists() else "# Performance\n"
    body = f"{BEGIN}\nCommand: `{command}`; machine: {machine()}.\n\n{report}{END}"
    if BEGIN in text:
        text = re.sub(re.escape(BEGIN) + ".*?" + re.escape(END), lambda _: body, text, flags=re.S)
    else:
        text = text.rstrip() + "\n\n## Monte-Carlo (benchmarks/montecarlo.py)\n\n" + body + "\n"
    path.write_text(text)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--quick", action="store_true", help="fewer steps (a smoke test)")
    p.add_argument("--write-docs", action="store_true")
    p.add_argument("--json", help="also write the raw measurements here")
    p.add_argument("--from-json", help="re-render the report of a saved --json run")
    p.add_argument(
        "--accelerator",
        choices=("auto", "none"),
        default="auto",
        help="'auto': add GPU rows where JAX finds one; 'none': CPU only",
    )
    p.add_argument(
        "--only-accelerator",
        action="store_true",
        help="skip the CPU rows (a GPU-only run; not for --write-docs)",
    )
    p.add_argument("--worker", help=argparse.SUPPRESS)
    p.add_argument("--precision", default="float64", help=argparse.SUPPRESS)
    p.add_argument("--cases", help=argparse.SUPPRESS)
    p.add_argument("--shared", action="store_true", help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.worker:
        return worker(args)
    if args.only_accelerator and (args.write_docs or args.accelerator == "none"):
        p.error("--only-accelerator: not with --write-docs or --accelerator none")
    if args.from_json:
        m = json.loads(Path(args.from_json).read_text())
        if "jax64" not in m:  # an --only-accelerator run
            print("\n".join(accelerator_table(m["accelerator"])))
            return
    else:
        accel = accelerator() if args.accelerator == "auto" else None
        if args.only_accelerator:
            if accel is None:
                sys.exit("--only-accelerator: JAX finds no accelerator on this machine")
            a = measure_accelerator(accel, ACCEL_QUICK if args.quick else ACCEL, args.repeats)
            print("\n".join(accelerator_table(a)))
            if args.json:
                Path(args.json).write_text(json.dumps({"accelerator": a}, indent=1))
            return
        m = measure(QUICK if args.quick else CASES, args.repeats)
        if accel is not None:
            m["accelerator"] = measure_accelerator(
                accel, ACCEL_QUICK if args.quick else ACCEL, args.repeats
            )
        m["command"] = "python benchmarks/montecarlo.py " + " ".join(sys.argv[1:])
    report = table(m)
    print(report)
    if args.json and not args.from_json:
        Path(args.json).write_text(json.dumps(m, indent=1))
    if args.write_docs:
        write_docs(report, m.get("command", "python benchmarks/montecarlo.py"))


if __name__ == "__main__":
    main()
