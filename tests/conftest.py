"""Test-wide settings: one thread for every numeric library (2 shared cores), caches in a temp dir."""

from __future__ import annotations

import os
import tempfile

# Must be set before numpy / torch / numba start their thread pools.
for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(var, "1")
os.environ.setdefault("TRACE_FORECAST_CACHE", tempfile.mkdtemp(prefix="trace-forecast-test-cache-"))
os.environ.setdefault("MPLBACKEND", "Agg")

try:  # torch is an extra; tests that need it import it themselves
    import torch

    torch.set_num_threads(1)
except ImportError:
    pass
