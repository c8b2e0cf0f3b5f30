"""The scene as an image: the annotated environment PNG a VLM sees with the text.

Drawn by ``viz.render.render_scene`` through a small Episode adapter (a request has none), with a
minimal matplotlib fallback; identical scenes share one rendering.
"""

from __future__ import annotations

import io
import math
import threading
from collections import OrderedDict
from typing import Any

import numpy as np

from ..core import ProposalRequest
from .context import start_time_s


def image_fingerprint(request: ProposalRequest) -> str:
    """A hash of everything :func:`render_request_png` draws (not k, seed or strategy), so
    requests that differ only in those can share one rendering."""
    import hashlib

    h = hashlib.sha256()
    e = request.estimate
    h.update(f"{request.scenario.id}|{request.scenario.source}|{request.t0_s!r}|{e.t_s!r}".encode())
    for a in (request.node, e.state, request.observer_state):
        h.update(np.ascontiguousarray(a, dtype=float).tobytes())
    h.update(repr((e.position_sigma_m, e.heading_sigma_rad, e.speed_sigma_mps)).encode())
    h.update(repr([(o.t_s, tuple(o.xy), o.sigma_m) for o in request.observations]).encode())
    for ex in request.memory.examples if request.memory is not None else []:
        h.update(ex.kind.encode())
        h.update(np.ascontiguousarray(ex.trajectory, dtype=float).tobytes())
    return h.hexdigest()


_PNG_CACHE: OrderedDict[str, bytes] = OrderedDict()  # fingerprint → PNG (process-wide LRU)
_PNG_LOCK = threading.Lock()
_PNG_CACHE_SIZE = 32


def cached_request_png(request: ProposalRequest) -> bytes:
    """:func:`render_request_png`, reusing the rendering of an identical scene (rendering takes
    ~0.3 s; a tree expansion asks about the same scene many times with other seeds or k)."""
    fp = image_fingerprint(request)
    with _PNG_LOCK:
        if fp in _PNG_CACHE:
            _PNG_CACHE.move_to_end(fp)
            return _PNG_CACHE[fp]
    png = render_request_png(request)
    with _PNG_LOCK:
        _PNG_CACHE[fp] = png
        while len(_PNG_CACHE) > _PNG_CACHE_SIZE:
            _PNG_CACHE.popitem(last=False)
    return png


class _RequestEpisode:
    """Just enough of an Episode for ``render_scene``: one update at the node's last time.

    Its time grid starts at ``request.t0_s``; ``target`` holds only the node (the past we
    assume), never a true future, so the image cannot leak the answer.
    """

    n_updates = 1

    def __init__(self, request: ProposalRequest) -> None:
        sc = request.scenario
        node = np.asarray(request.node, dtype=float)
        self._k = len(node) - 1
        self.update_times_s = np.array([start_time_s(request)])
        self.target = node
        t = request.t0_s + np.arange(self._k + sc.n_steps + 1) * sc.dt_s
        self.observer = sc.observer.states(t)
        self.observations = tuple(request.observations)
        self._estimate = request.estimate

    def update_step(self, update_index: int) -> int:
        return self._k

    def estimate(self, update_index: int) -> Any:
        return self._estimate


def render_request_png(request: ProposalRequest) -> bytes:
    """The annotated environment as PNG bytes, from ``viz.render.render_scene`` when it is there.

    A request has no Episode; a small adapter (:class:`_RequestEpisode`) gives ``render_scene``
    the observations, the estimate and the observer at the node's time. The feedback memory is
    drawn as hypotheses coloured by kind, the node (if longer than one state) as ``unknown``.
    Falls back to a minimal matplotlib map if the renderer is missing or rejects the adapter.
    """
    hyps, labels = _memory_batch(request)
    node = np.asarray(request.node, dtype=float)
    if len(node) > 1:
        hyps = node[None] if hyps is None else _stack_ragged([*hyps, node])
        labels = [*(labels or []), "unknown"]
    try:
        from ..viz.render import render_scene
    except ImportError:
        return _fallback_png(request, hyps)
    title = f"{request.scenario.id}  t = {start_time_s(request):g} s"
    try:
        return render_scene(
            request.scenario,
            episode=_RequestEpisode(request),
            update_index=0,
            hypotheses=hyps,
            verdicts=labels,
            title=title,
        )
    except (AttributeError, TypeError, IndexError) as e:  # renderer changed its Episode needs
        import logging

        logging.getLogger(__name__).warning("render_scene rejected the request adapter: %s", e)
        return _fallback_png(request, hyps)


def _stack_ragged(trajs: list[np.ndarray]) -> np.ndarray:
    """Trajectories of different lengths as one batch: shorter ones padded with their last row."""
    t = max(len(x) for x in trajs)
    return np.stack([np.vstack([x, np.repeat(x[-1:], t - len(x), axis=0)]) for x in trajs])


def _memory_batch(request: ProposalRequest) -> tuple[np.ndarray | None, list[str] | None]:
    """Memory examples as one batch, with their kinds as labels (feasible/rejected/edge_case)."""
    mem = request.memory
    if mem is None or not mem.examples:
        return None, None
    batch = _stack_ragged([np.asarray(e.trajectory, dtype=float) for e in mem.examples])
    return batch, [e.kind for e in mem.examples]


def _fallback_png(request: ProposalRequest, hyps: np.ndarray | None) -> bytes:
    """A minimal matplotlib map (used until ``viz.render`` exists); deterministic bytes."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt
    from matplotlib.patches import Polygon as MplPolygon

    sc = request.scenario
    fig, ax = plt.subplots(figsize=(6, 6), dpi=80)
    try:
        xmin, ymin, xmax, ymax = sc.bounds
        ax.set_xlim(xmin, xmax)
        ax.set_ylim(ymin, ymax)
        ax.set_aspect("equal")
        nav = sc.navigable
        for g in getattr(nav, "geoms", [nav]):
            ax.add_patch(MplPolygon(np.asarray(g.exterior.coords), fc="#dde8f0", ec="none"))
        for p in sc.obstacles:
            ax.add_patch(MplPolygon(np.asarray(p.exterior.coords), fc="#555555", ec="k"))
        for p in sc.restricted:
            ax.add_patch(
                MplPolygon(np.asarray(p.exterior.coords), fc="#f4b6b6", ec="r", hatch="//")
            )
        for lane in sc.lanes:
            c = lane.centerline
            ax.plot(c[:, 0], c[:, 1], "--", color="#888888", lw=1)
        if hyps is not None:
            for h in hyps:
                ax.plot(h[:, 0], h[:, 1], color="tab:green", lw=1, alpha=0.7)
        node = np.asarray(request.node)
        ax.plot(node[:, 0], node[:, 1], color="tab:orange", lw=2)
        s = node[-1]
        ax.arrow(s[0], s[1], math.cos(s[2]), math.sin(s[2]), color="tab:red", width=0.1)
        for o in request.observations:
            ax.plot(o.xy[0], o.xy[1], "x", color="tab:red")
        ob = np.asarray(request.observer_state)
        ax.plot(ob[0], ob[1], "s", color="tab:blue")
        ax.set_title(f"{sc.id} t={start_time_s(request):.1f}s")
        buf = io.BytesIO()
        fig.savefig(buf, format="png", metadata={"Software": None})
        return buf.getvalue()
    finally:
        plt.close(fig)
