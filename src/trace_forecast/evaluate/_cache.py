"""The on-disk cache of Γ* (see :func:`trace_forecast.evaluate.groundtruth.ground_truth`).

Entries are ``.npz`` files under ``cache_dir``, ``$TRACE_FORECAST_CACHE`` or
``~/.cache/trace-forecast``, keyed by scenario id + spec hash + rounded estimate + lattice + code
version, and for a scenario with recorded traffic (an imported CommonRoad file) a hash of the
recording (every vehicle's recorded and smoothed states, shape, type and the target id: the
other vehicles are moving agents of the world model, and they are not in the spec); read with
``allow_pickle=False``, written atomically.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from ..core import StateEstimate
from ..scenario.scenario import Scenario

CODE_VERSION = 3  # bump when the enumeration changes: old cache entries then miss
_ROUND = 4  # decimals the estimate is rounded to in the cache key (0.1 mm, 0.1 mrad)


def _spec_hash(sc: Scenario) -> str:
    """The scenario's identity for Γ*: its spec, and for recorded traffic its recording.

    Used for the cache key and by ``groundtruth.default_world`` / ``_is_standard_world`` (one
    WorldModel per identity). A scenario without a recording (every built-in task) hashes its spec
    alone, exactly as before, so its keys and cache entries are unchanged."""
    spec = sc.spec.model_dump_json().encode()
    rec = _recording_hash(sc)
    if rec is None:
        return hashlib.sha256(spec).hexdigest()
    return hashlib.sha256(spec + b"|recording=" + rec.encode()).hexdigest()


def _recording_hash(sc: Scenario) -> str | None:
    """SHA-256 of the scenario's recording (None without one): the states the world model
    separates the target from and the truth is scored against, none of which is in the spec."""
    rec = getattr(sc, "recording", None)
    if rec is None:
        return None
    h = hashlib.sha256()
    h.update(json.dumps([float(rec.dt_s), getattr(sc, "target_id", None)]).encode())
    for v in rec.vehicles:
        h.update(
            json.dumps(
                [int(v.id), str(v.type), float(v.length_m), float(v.width_m), int(v.t0_step)]
            ).encode()
        )
        for a in (v.raw, v.states):
            arr = np.ascontiguousarray(a, dtype=np.float64)
            h.update(str(arr.shape).encode())
            h.update(arr.tobytes())
    return h.hexdigest()


def cache_root(cache_dir: str | os.PathLike | None = None) -> Path:
    """Where Γ* entries live: ``cache_dir``, else ``$TRACE_FORECAST_CACHE``, else ~/.cache."""
    if cache_dir is not None:
        return Path(cache_dir)
    env = os.environ.get("TRACE_FORECAST_CACHE")
    return Path(env) if env else Path.home() / ".cache" / "trace-forecast"


def config_hash(sc: Scenario, estimate: StateEstimate) -> str:
    """Cache key of Γ* for this scenario spec, (rounded) estimate and lattice."""
    st = np.asarray(estimate.state, dtype=float)[:4]
    doc = {
        "id": sc.id,
        "spec": _spec_hash(sc),
        "t_s": round(float(estimate.t_s), _ROUND),
        "state": [round(float(c), _ROUND) + 0.0 for c in st],
        "sigmas": [
            round(float(estimate.position_sigma_m), _ROUND),
            round(float(estimate.heading_sigma_rad), _ROUND),
            round(float(estimate.speed_sigma_mps), _ROUND),
        ],
        "lattice": sc.spec.evaluation.lattice.model_dump(mode="json"),
        "code": CODE_VERSION,
    }
    return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()[:24]


def _rounded(estimate: StateEstimate) -> StateEstimate:
    """The estimate the cache key stands for, so a hit and a miss enumerate from the same state."""
    st = np.round(np.asarray(estimate.state, dtype=float)[:4], _ROUND)
    return StateEstimate(
        t_s=round(float(estimate.t_s), _ROUND),
        state=st,
        position_sigma_m=round(float(estimate.position_sigma_m), _ROUND),
        heading_sigma_rad=round(float(estimate.heading_sigma_rad), _ROUND),
        speed_sigma_mps=round(float(estimate.speed_sigma_mps), _ROUND),
    )


def _load(path: Path, key: str) -> dict[str, np.ndarray] | None:
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except (OSError, ValueError, EOFError):
        return None  # missing or corrupt: recompute
    if str(data.get("config_hash", "")) != key:
        return None
    return data


def _save(path: Path, **arrays: Any) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f"{path.stem}.{os.getpid()}.tmp.npz")
    np.savez(tmp, **arrays)
    os.replace(tmp, path)  # atomic: a concurrent reader never sees a half-written file


def fingerprint(a: np.ndarray) -> np.ndarray:
    """``(2,) uint64``: wrapping sum and xor of the array's 64-bit words (any change to one
    element changes both; a few ms for 36 MB, where a cryptographic hash takes ~30 ms)."""
    v = np.ascontiguousarray(a, dtype=np.float64).reshape(-1).view(np.uint64)
    if v.size == 0:
        return np.zeros(2, np.uint64)
    return np.array([np.add.reduce(v, dtype=np.uint64), np.bitwise_xor.reduce(v)], np.uint64)
