"""Scale-out: a Monte-Carlo study over 2 ``jax.distributed`` CPU processes gives the
metrics of 1 process.

Each process initialises ``jax.distributed`` on a loopback coordinator and owns
one CPU device; ``montecarlo.evaluate`` shards the samples over the global
devices (``shard_map`` on a one-axis mesh spanning both processes) and
``process_allgather`` brings every sample to every host. On several hosts the
same program runs with the coordinator's address (docs/robustness.md).
"""

import json
import socket
import subprocess
import sys
import textwrap

import numpy as np
import pytest

CHILD = textwrap.dedent("""
    import json, sys
    port, pid, nproc, out = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), sys.argv[4]
    import jax
    jax.config.update("jax_enable_x64", True)
    jax.config.update("jax_platforms", "cpu")
    if nproc > 1:
        jax.distributed.initialize(f"127.0.0.1:{port}", num_processes=nproc, process_id=pid)
    import numpy as np
    import jgsmc as J
    from jax.experimental import multihost_utils
    from jgsmc import montecarlo as mc
    from jgsmc.distributions import FieldDist, Sampler
    z = np.zeros(2)
    mass = FieldDist("mass_offset", "uniform", z - 0.2, z + 0.2, z, z, z, False)
    phase = FieldDist("dist_phase", "uniform", z - 3.0, z + 3.0, z, z, z, False)
    sampler = Sampler(J.paper_scenario(), (mass, phase))
    scn = jax.device_get(sampler.sample(jax.random.key(0), 6))  # padded to 6 on 2 devices
    sim = J.Sim(1e-3, 300, 0.1)
    m = mc.evaluate(J.TWO_LINK, J.GSMC(), J.paper_gsmc_gains(), scn, sim,
                    varying=sampler.varying())
    if nproc > 1:
        m = multihost_utils.process_allgather(m, tiled=True)
    m = jax.device_get(m)
    assert len(jax.devices()) == nproc and len(jax.local_devices()) == 1
    if pid == 0:
        json.dump({k: np.asarray(v, float).tolist() for k, v in m._asdict().items()},
                  open(out, "w"))
""")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _run(tmp_path, nproc: int) -> dict:
    out, port = tmp_path / f"metrics-{nproc}.json", _free_port()
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", CHILD, str(port), str(i), str(nproc), str(out)],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for i in range(nproc)
    ]
    for p in procs:
        _, err = p.communicate(timeout=300)
        assert p.returncode == 0, err[-2000:]
    return json.loads(out.read_text())


@pytest.mark.slow
def test_two_distributed_processes_give_the_metrics_of_one(tmp_path):
    one, two = _run(tmp_path, 1), _run(tmp_path, 2)
    assert set(one) == set(two)
    for k in one:
        a, b = np.asarray(one[k], float), np.asarray(two[k], float)
        assert a.shape == b.shape and a.shape[0] == 6
        same = (np.isnan(a) & np.isnan(b)) | (np.abs(a - b) <= 1e-12 * np.maximum(1, np.abs(a)))
        assert same.all(), k
    assert np.ptp(np.asarray(one["rms"])[:, 0]) > 0  # the samples do differ
