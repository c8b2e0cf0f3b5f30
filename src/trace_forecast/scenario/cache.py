"""A per-scenario cache: values a stage derives from a scenario, owned by that stage.

A :class:`~trace_forecast.scenario.scenario.Scenario` is frozen data shared process-wide by
``make_scenario``'s cache, so a stage must not write into it; each stage that derives something
from a map (the critic's raster, the offline proposer's lane orders) keeps its own
:class:`SceneCache` instead.
"""

from __future__ import annotations

import threading
import weakref
from collections.abc import Callable, Hashable
from typing import Any, TypeVar

T = TypeVar("T")


class SceneCache:
    """Values a stage derives from a scenario (a raster, tensors, lane orders), per live
    scenario object: an entry goes when its scenario is garbage collected.

    Each stage owns its own instance (the scenario is frozen data, shared process-wide by
    ``make_scenario``'s cache). Keyed by the object, not its content: a Scenario holds lists, so it has no hash, and
    two equal scenarios each build their own entry once.
    """

    def __init__(self) -> None:
        self._by_id: dict[int, tuple[weakref.ref, dict[Hashable, Any]]] = {}
        self._lock = threading.Lock()

    def get(self, scenario: Any, key: Hashable, build: Callable[[], T]) -> T:
        """The value under ``key`` for ``scenario``, built by ``build()`` on first use."""
        vals = self._values(scenario)
        if key not in vals:
            value = build()  # outside the lock: a build may itself read the cache
            vals.setdefault(key, value)
        return vals[key]

    def _values(self, scenario: Any) -> dict[Hashable, Any]:
        i = id(scenario)
        with self._lock:
            slot = self._by_id.get(i)
            if slot is None or slot[0]() is not scenario:
                # The callback runs while the scenario is freed, before its id can be reused.
                ref = weakref.ref(scenario, lambda _r, i=i: self._by_id.pop(i, None))
                slot = (ref, {})
                self._by_id[i] = slot
            return slot[1]

    def __len__(self) -> int:
        return len(self._by_id)


# The critic's cache of everything per scenario (read by raster, loss and inference).
