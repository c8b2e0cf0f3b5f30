"""The offline proposer: an embedded stand-in for a VLM that reads the structured scene.

It is NOT a VLM and its numbers must never be presented as VLM numbers (docs/offline.md). It
plays the VLM's part in the loop honestly:

* a prior over manoeuvres that favours the common ones (keep lane / course and speed, gentle
  changes, the rule-typical action), sampled as parameter vectors and rolled out with the
  project's kinematic model;
* realistic imperfection: some candidates "believe" looser limits than the true ones (too tight
  turns, too hard acceleration), pure pursuit cuts corners, port alterations and shifts into the
  oncoming lane are in the prior — so some proposals break limits, the map or the rules;
* in-context adaptation from ``request.memory`` only (it never consults the world model or Γ*):
  candidates near rejected examples are down-weighted by a kernel, near feasible examples and
  edge cases up-weighted, feasible / edge examples are imitated (their controls replayed from the
  node), and reason codes temper the prior (kin.* rejections shrink the believed-limit slop,
  map / lane rejections shrink lookahead and lateral offsets).

Modules, in the order one call uses them:

* :mod:`.prior`: the numbers, as versioned data (``prior-v1.yaml``, validated with pydantic);
* :mod:`.routes`, :mod:`.encounter`, :mod:`.scene`: reading the scene (routes through the lane
  network, the COLREG encounter with the observer, rules);
* :mod:`.candidates`, :mod:`.sampling`: the manoeuvre families and the prior over their
  parameters;
* :mod:`.pursuit`: rolling candidates out (pure pursuit over :mod:`trace_forecast.kinematics`);
* :mod:`.adaptation`: the feedback update, imitation and the diverse pick;
* :mod:`.proposer`: :class:`OfflineProposer`, the rationale.

Deterministic per (seed, request): the generator is seeded from ``seed`` and a stable hash of the
request's contents.
"""

from __future__ import annotations

from .adaptation import (
    DUPLICATE_DAMPING,
    DUPLICATE_FRACTION,
    EDGE_GAIN,
    FEASIBLE_GAIN,
    KERNEL_FRACTION,
    REJECT_STRENGTH,
    TRANSFER_REASONS,
    kernel,
)
from .prior import PRIOR, PRIOR_VERSION, Prior, load_prior, parse_prior
from .proposer import POOL_SIZE, OfflineProposer, request_digest

__all__ = [
    "DUPLICATE_DAMPING",
    "DUPLICATE_FRACTION",
    "EDGE_GAIN",
    "FEASIBLE_GAIN",
    "KERNEL_FRACTION",
    "POOL_SIZE",
    "PRIOR",
    "PRIOR_VERSION",
    "REJECT_STRENGTH",
    "TRANSFER_REASONS",
    "OfflineProposer",
    "Prior",
    "kernel",
    "load_prior",
    "parse_prior",
    "request_digest",
]
