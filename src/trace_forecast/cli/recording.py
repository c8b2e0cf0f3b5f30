"""``--transcript`` and ``--vlm-cache``: record a VLM run so that ``--vlm replay:FILE`` repeats it for free.

The proposer registry reads ``$TRACE_FORECAST_VLM_TRANSCRIPT`` and ``$TRACE_FORECAST_VLM_CACHE``
(`propose/registry.py`); setting them here, before any proposer exists, also reaches the bench's
worker processes, which inherit the environment.
"""

from __future__ import annotations

import os
from pathlib import Path

TRANSCRIPT_HELP = "append every VLM call to this JSONL transcript (replay with --vlm replay:FILE)"
CACHE_HELP = "on-disk VLM response cache directory (a repeated request costs nothing)"


def record_vlm(transcript: Path | None, vlm_cache: Path | None) -> None:
    """Point the proposer registry at a transcript file and/or a response cache."""
    if transcript is not None:
        transcript.parent.mkdir(parents=True, exist_ok=True)
        os.environ["TRACE_FORECAST_VLM_TRANSCRIPT"] = str(transcript.resolve())
    if vlm_cache is not None:
        vlm_cache.mkdir(parents=True, exist_ok=True)
        os.environ["TRACE_FORECAST_VLM_CACHE"] = str(vlm_cache.resolve())
