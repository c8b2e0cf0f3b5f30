"""Fuzzing the two file boundaries (issue 11): scenario YAML and trajectory FILEs.

Whatever the file, loading and checking it ends in either a valid result or one TraceError with a
message, never another exception (a traceback); and when a file is accepted, the rules it declares
still bite: a known rule-breaking trajectory is still rejected.

Deterministic and bounded: ``derandomize=True`` with no example database, a fixed number of
examples, no deadline (the 2 shared CI cores make per-example times noisy); both tests together
run in well under 2 minutes.
"""

from __future__ import annotations

import copy
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from trace_forecast.cli.check_cmds import check_file
from trace_forecast.errors import TraceError
from trace_forecast.scenario.registry import make_scenario
from trace_forecast.sim.episode import make_episode
from trace_forecast.world.model import WorldModel

BUILTIN = Path(__file__).parents[1] / "src/trace_forecast/scenario/builtin"
SOURCES = {p.stem: p.read_text() for p in sorted(BUILTIN.glob("T[14]-*.yaml"))}
FUZZ = settings(
    max_examples=70,
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
# Values a hostile or careless user puts where a field was.
ODD = st.sampled_from(
    [True, False, None, "x", "1.5", "", math.nan, math.inf, -math.inf, -1, 0, 0.0, 1e9, 1e300,
     -1e300, 2**63, [], {}, [1, 2], {"a": 1}, [[0, "a"]], "[x, y]", "[/]"]
)  # fmt: skip


def _leaves(node: Any, path: tuple = ()) -> list[tuple]:
    """Every path to a value in a parsed YAML tree (mappings and lists included)."""
    out = [path] if path else []
    if isinstance(node, dict):
        for k, v in node.items():
            out += _leaves(v, (*path, k))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            out += _leaves(v, (*path, i))
    return out


def _set(tree: Any, path: tuple, op: str, value: Any) -> None:
    parent = tree
    for k in path[:-1]:
        parent = parent[k]
    key = path[-1]
    if op == "drop":
        del parent[key]
    elif op == "retype":
        parent[key] = value
    elif (
        op == "nudge"
        and isinstance(parent[key], (int, float))
        and not isinstance(parent[key], bool)
    ):
        parent[key] = parent[key] * value if isinstance(value, float) else -parent[key]


@st.composite
def scenario_text(draw) -> tuple[str, bytes]:
    """A built-in scenario's text, mutated: structurally (drop / retype / scale a field, several
    times) or textually (duplicate a line, cut, splice random bytes)."""
    name = draw(st.sampled_from(sorted(SOURCES)))
    text = SOURCES[name]
    kind = draw(st.sampled_from(["tree", "tree", "tree", "tree", "dup", "cut", "bytes"]))
    if kind == "tree":
        tree = yaml.safe_load(text)
        for _ in range(draw(st.integers(1, 3))):
            paths = _leaves(tree)
            path = paths[draw(st.integers(0, len(paths) - 1))]
            op = draw(st.sampled_from(["drop", "retype", "nudge", "nudge"]))
            value = draw(ODD) if op == "retype" else draw(st.sampled_from([0.0, -1.0, 1e-9, 1e6]))
            try:
                _set(tree, path, op, copy.deepcopy(value))
            except (KeyError, IndexError, TypeError):
                pass  # an earlier mutation removed the parent
        return name, yaml.safe_dump(tree, allow_unicode=True).encode()
    lines = text.splitlines(keepends=True)
    i = draw(st.integers(0, len(lines) - 1))
    if kind == "dup":
        return name, "".join([*lines[: i + 1], lines[i], *lines[i + 1 :]]).encode()
    raw = text.encode()
    if kind == "cut":
        return name, raw[: draw(st.integers(0, len(raw)))]
    at = draw(st.integers(0, len(raw)))
    return name, raw[:at] + draw(st.binary(min_size=1, max_size=12)) + raw[at:]


def _breakers(sc, t0_s: float = 4.0) -> dict[str, np.ndarray]:
    """Trajectories that break a rule of ``sc`` whatever else the file says: sitting on the
    observer (sep.observer, when the scenario has it) and moving at 3x the speed limit."""
    n = sc.n_steps + 1
    out = {}
    if sc.rule("sep.observer") is not None:
        out["sep.observer"] = sc.observer.states(t0_s + sc.dt_s * np.arange(n))
    v = 3.0 * sc.limits.max_speed_mps
    s = sc.spec.target.initial
    x = s.x + v * sc.dt_s * np.arange(n)
    out["kin.speed"] = np.c_[x, np.full(n, s.y), np.zeros(n), np.full(n, v)]
    return out


@FUZZ
@given(case=scenario_text())
def test_fuzz_scenario_files(tmp_path, case):
    name, raw = case
    p = tmp_path / f"{name}.yaml"
    p.write_bytes(raw)
    try:
        sc = make_scenario(p)
        wm = WorldModel(sc)
        ep = make_episode(sc, 0)
    except TraceError as e:
        assert str(e).strip(), "an error must say what is wrong"
        event(f"refused: {type(e).__name__}")
        return
    event("accepted")
    assert np.isfinite(ep.target).all(), "an accepted scenario simulates a finite episode"
    for code, traj in _breakers(sc).items():
        v = wm.check(traj[None], t0_s=4.0)
        assert not v.feasible[0] and code in v.reasons[0], f"{code} silently off in {name}"


# --- trajectory FILEs ---------------------------------------------------------------------------
TASK = "T4"
SC = make_scenario(TASK)
NUM = st.floats(-300, 300, allow_nan=False, allow_infinity=False)
CELL = st.one_of(NUM, NUM, NUM, st.integers(-300, 300), ODD)
ROW = st.one_of(
    st.lists(NUM, min_size=4, max_size=4),
    st.lists(NUM, min_size=2, max_size=2),
    st.lists(CELL, min_size=0, max_size=5),
    ODD,
)


def breaker(t0_s: float) -> np.ndarray:
    """Sitting on T4's observer from ``t0_s``: breaks sep.observer."""
    return SC.observer.states(t0_s + SC.dt_s * np.arange(SC.n_steps + 1))


@st.composite
def trajectory_file(draw) -> tuple[bytes, bool]:
    """A FILE whose first trajectory breaks sep.observer at its ``t0_s``, with one fault of a
    drawn kind (or none). ``structural`` is False when raw bytes were spliced in: then only
    "clean error or valid result" is asserted (the splice may have moved the breaker)."""
    mode = draw(st.sampled_from(["valid", "valid", "t0", "dt", "traj", "top", "splice"]))
    t0 = draw(st.one_of(st.just(4.0), NUM)) if mode != "t0" else draw(ODD)
    real = isinstance(t0, int | float) and not isinstance(t0, bool) and abs(t0) < 1e6
    base = breaker(float(t0) if real else 4.0)
    doc: dict[str, Any] = {"t0_s": t0, "dt_s": SC.dt_s if mode != "dt" else draw(ODD)}
    for key in ("t0_s", "dt_s"):
        if mode == key[:2] and draw(st.integers(0, 3)) == 0:
            del doc[key]  # missing rather than wrong
    trajs: list[Any] = [base.tolist()]
    for _ in range(draw(st.integers(0, 3))):
        t = base + draw(st.floats(-50, 50))
        trajs.append(t[: draw(st.integers(2, len(t))), : draw(st.sampled_from([2, 4]))].tolist())
    if mode == "traj":
        bad = draw(st.one_of(st.lists(ROW, max_size=6), ODD))
        trajs.insert(draw(st.integers(1, len(trajs))), bad)
    doc["trajectories"] = trajs if mode != "top" or draw(st.booleans()) else draw(ODD)
    if draw(st.booleans()):
        doc["usage"] = {"calls": 1}  # extra keys (propose output) are allowed
    items = list(doc.items())
    items = [items[i] for i in draw(st.permutations(range(len(items))))]
    top = dict(items) if mode != "top" or draw(st.booleans()) else draw(ODD)
    raw = json.dumps(top).encode()  # json writes NaN / Infinity literals for odd floats
    if mode == "splice":
        at = draw(st.integers(0, len(raw)))
        return raw[:at] + draw(st.binary(max_size=8)) + raw[at + draw(st.integers(0, 3)) :], False
    return raw, True


@FUZZ
@given(case=trajectory_file())
def test_fuzz_trajectory_files(tmp_path, case):
    raw, structural = case
    p = tmp_path / "f.json"
    p.write_bytes(raw)
    try:
        out = check_file(TASK, p)
    except TraceError as e:
        assert str(e).strip()
        event(f"refused: {getattr(e, 'field', '?').split('[')[0]}")
        return
    event(f"accepted ({'breaker checked' if structural else 'spliced'})")
    doc = json.loads(raw.decode("utf-8-sig"))
    assert isinstance(out, list) and len(out) == len(doc["trajectories"])
    assert all(set(v) == {"feasible", "reasons", "first_violation_step"} for v in out)
    t0 = doc["t0_s"]
    assert isinstance(t0, (int, float)) and not isinstance(t0, bool) and math.isfinite(t0)
    if structural and abs(t0) < 1e6:
        assert "sep.observer" in out[0]["reasons"], "a file was accepted with the rule off"
