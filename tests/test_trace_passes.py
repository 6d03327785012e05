"""How often JAX's transformations trace the rollout's step body: once each.

``lax.scan``'s rules for ``vmap`` and ``jvp`` iterate to a fixpoint of which
carries are batched or have a tangent, tracing the whole body once per pass;
a carry that starts as a constant and changes kind after one step costs a
second pass, and nested scans (checkpointed segments around looped RK4
stages) multiply the passes. ``jgsmc.integrators.tied`` starts every carry as
what the step makes of it. Before it, the batched gradient below batched the
vector field 4 times and differentiated it at least twice; configs/panda-tune.toml's
loss and gradient traced in 92.5 s instead of 56.1 s (benchmarks/trace_passes.py,
docs/performance.md). This counts the passes (no timing).
"""

import collections

import jax
import jax.numpy as jnp
import pytest
from jax._src.interpreters import ad, batching

import jgsmc as J
from jgsmc import integrators
from jgsmc import scan as rollout_module


def _size(jaxpr) -> int:
    return len(getattr(jaxpr, "jaxpr", jaxpr).eqns)


@pytest.fixture
def passes(monkeypatch):
    """Every jaxpr that ``vmap`` and ``jvp`` transform whole, by rule: name -> sizes."""
    jax.clear_caches()  # traced and transformed jaxprs are cached: count from scratch
    seen = collections.defaultdict(list)
    for module, name in ((batching, "batch_jaxpr"), (ad, "jvp_jaxpr")):
        original = getattr(module, name)

        def counted(jaxpr, *args, _name=name, _original=original, **kwargs):
            seen[_name].append(_size(jaxpr))
            return _original(jaxpr, *args, **kwargs)

        monkeypatch.setattr(module, name, counted)
    return seen


def _gradient_jaxpr():
    """The gradient in the gains of the summed ISE of 4 vmapped rollouts: segments
    of 10 steps checkpointed around RK4's looped stages (three nested scans)."""
    sim = J.Sim(1e-3, 40, save=J.SaveAt(None), checkpoint=J.Checkpoint(10))
    sim = sim._replace(solver=J.Solver("rk4-loop"))
    scn = J.paper_scenario()
    amps = jnp.array([0.0, 0.2, 0.5, 1.0])
    batch = jax.vmap(
        lambda a: scn._replace(uncertainty=scn.uncertainty._replace(dist_amp=jnp.full(2, a)))
    )(amps)

    def loss(gains):
        def one(s):
            return jnp.sum(J.rollout(J.TWO_LINK, J.GSMC(), gains, s, sim).metrics.ise)

        return jnp.sum(jax.vmap(one)(batch))

    return jax.make_jaxpr(jax.grad(loss))(J.paper_gsmc_gains())


@pytest.mark.slow
def test_the_vector_field_is_batched_once_and_differentiated_once(passes):
    _gradient_jaxpr()
    field = max(passes["batch_jaxpr"])  # the largest body: one field evaluation
    assert field > 300, passes
    assert passes["batch_jaxpr"].count(field) == 1, sorted(passes["batch_jaxpr"])[-6:]
    assert sum(n >= field for n in passes["jvp_jaxpr"]) == 1, sorted(passes["jvp_jaxpr"])[-6:]


@pytest.mark.slow
def test_without_the_tied_carries_the_field_is_traced_again(passes, monkeypatch):
    # The same count with ``tied`` switched off: what the test above guards against.
    untied = lambda carry, *inputs: carry  # noqa: E731
    monkeypatch.setattr(integrators, "tied", untied)
    monkeypatch.setattr(rollout_module, "tied", untied)
    _gradient_jaxpr()
    field = max(passes["batch_jaxpr"])
    assert passes["batch_jaxpr"].count(field) >= 2, sorted(passes["batch_jaxpr"])[-6:]
    assert sum(n >= field for n in passes["jvp_jaxpr"]) >= 2, sorted(passes["jvp_jaxpr"])[-6:]
