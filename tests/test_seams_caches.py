"""Caches owned by the stage that fills them (the critic's per-scenario cache, not a private field
of the shared Scenario), and one request fingerprint for replay and the response cache (issue 9)."""

from __future__ import annotations

import dataclasses
import gc
import hashlib
import json

import numpy as np

from trace_forecast import make_scenario
from trace_forecast.critic import raster
from trace_forecast.critic.raster import SceneCache, scenario_raster
from trace_forecast.propose.cache import RequestFingerprint, cache_key, request_key
from trace_forecast.scenario.scenario import Scenario


def test_scenario_has_no_private_cache_field():
    assert "_extra" not in {f.name for f in dataclasses.fields(Scenario)}
    assert not hasattr(make_scenario("T1"), "_extra")


def test_scene_cache_builds_once_per_scenario_object_and_forgets_it():
    cache = SceneCache()
    builds = []

    def build(tag):
        builds.append(tag)
        return [tag]

    a = make_scenario("T1")
    b = dataclasses.replace(a)  # equal content, another object: its own entry
    assert cache.get(a, "k", lambda: build("a")) == ["a"]
    assert cache.get(a, "k", lambda: build("again")) == ["a"]
    assert cache.get(b, "k", lambda: build("b")) == ["b"]
    assert cache.get(a, "other", lambda: build("a2")) == ["a2"]
    assert builds == ["a", "b", "a2"] and len(cache) == 2
    del b
    gc.collect()
    assert len(cache) == 1  # the entry went with its scenario


def test_the_raster_is_cached_by_the_critic(monkeypatch):
    sc = dataclasses.replace(make_scenario("T3"))  # a fresh object: nothing cached for it yet
    calls = []
    real = raster.build_raster

    def counted(s):
        calls.append(s)
        return real(s)

    monkeypatch.setattr(raster, "build_raster", counted)
    r1 = scenario_raster(sc)
    r2 = scenario_raster(sc)
    assert r1 is r2 and calls == [sc]
    np.testing.assert_array_equal(r1.grid, real(sc).grid)


def _old_canonical(fields):
    # The encoding every stored cache entry and transcript was keyed with, restated here.
    return hashlib.sha256(
        json.dumps(fields, sort_keys=True, separators=(",", ":"), default=str).encode()
    ).hexdigest()


def test_one_fingerprint_keeps_the_stored_keys():
    fp = RequestFingerprint("tot", "3", "sys text", "user text", 7)
    assert fp.request_key == _old_canonical(
        {"prompt": "tot", "version": "3", "system": "sys text", "user": "user text", "seed": 7}
    )
    assert fp.request_key == request_key("tot", "3", "sys text", "user text", 7)
    kw = dict(
        model="m",
        base_url="http://user:pw@host:8000/v1",
        image_sha256="abc",
        temperature=0.2,
        schema={"type": "object"},
        max_output_tokens=2048,
    )
    expected = _old_canonical(
        {
            "model": "m",
            "base_url": "http://host:8000/v1",  # credentials never enter the key
            "prompt": "tot",
            "version": "3",
            "system": "sys text",
            "user": "user text",
            "image": "abc",
            "temperature": 0.2,
            "seed": 7,
            "schema": _old_canonical({"type": "object"}),
            "max_output_tokens": 2048,
        }
    )
    assert fp.cache_key(**kw) == expected
    assert (
        cache_key(
            prompt_name="tot", prompt_version="3", system="sys text", user="user text", seed=7, **kw
        )
        == expected
    )
    assert RequestFingerprint("tot", "3", "sys text", "user text", 8).request_key != fp.request_key


def test_replay_and_live_backends_key_a_request_alike():
    from trace_forecast.cli.propose_cmds import build_request
    from trace_forecast.propose.transcript import fingerprint, render_messages
    from trace_forecast.sim.episode import make_episode

    sc = make_scenario("T3")
    req = build_request(sc, make_episode(sc, 0), 0, k=3, seed=2)
    fp = fingerprint(req, 5 + req.seed)
    name, version, system, user = render_messages(req)
    assert (fp.prompt_name, fp.prompt_version, fp.system, fp.user, fp.seed) == (
        name,
        version,
        system,
        user,
        7,
    )
