"""The counterfactual critic N_φ (paper §IV-B): parents in, K counterfactuals each out.

Torch is needed only when a critic is built (extra ``critic``); importing this package is light::

    from trace_forecast.critic import load_critic
    critic = load_critic()                       # the shipped, checked checkpoint
    cf = critic.counterfactuals(sc, parents, t0_s, observations)   # (B, K, T, 4)
"""

from __future__ import annotations

from .._lazy import lazy_getattr
from .config import CriticConfig

_LAZY = {
    "load_critic": "trace_forecast.critic.inference:load_critic",
    "CounterfactualCritic": "trace_forecast.critic.inference:CounterfactualCritic",
    "train_critic": "trace_forecast.critic.train:train_critic",
    "evaluate_critic": "trace_forecast.critic.evaluate:evaluate_critic",
}

__all__ = ["CriticConfig", *sorted(_LAZY)]


__getattr__ = lazy_getattr(__name__, _LAZY, globals())
