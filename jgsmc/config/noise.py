"""Whether a run's rollouts add measurement noise: decided once, here, for every command.

``Control.measurement_noise`` switches on the noise the controller sees
(``noise_q``/``noise_dq`` times a normal draw per step, jgsmc.scan). It is on
where a noise level can be above zero: the config's own ``[scenario.uncertainty]``
or any draw of the run's distributions (a Monte-Carlo or a tuning sampler); a
``[montecarlo] measurement_noise = true|false`` overrides that.
"""

from __future__ import annotations

NOISE_FIELDS = ("noise_q", "noise_dq")


def measurement_noise(scenario: dict, sampler=None, override: bool | None = None) -> bool:
    """Whether the rollouts need ``Control(measurement_noise=True)``.

    Args:
      scenario: a resolved ``[scenario]`` table (``Config.scenario``).
      sampler: the ``jgsmc.distributions.Sampler`` the run draws its arms from,
        if any: noise is on when one of its noise distributions can draw a level > 0.
      override: a value the config gives explicitly (checked to be a bool), if any.
    """
    if override is not None:
        return override
    unc = scenario["uncertainty"]
    if any(x > 0 for key in NOISE_FIELDS for x in unc[key]):
        return True
    if sampler is None:
        return False
    import numpy as np

    from jgsmc.distributions import centre, support

    return any(
        bool(np.any(support(d, centre(sampler.base, d.field))[1] > 0))
        for d in sampler.dists
        if d.field in NOISE_FIELDS
    )
