"""Trajectory FILEs are validated at the boundary: one clear error (file, field path, fix) or the
verdicts, never a traceback and never a rule silently switched off (issue 11, items 2, 7, 10)."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from trace_forecast.cli.check_cmds import check_file, check_verdicts
from trace_forecast.errors import TrajectoryError, TrajectoryFileError
from trace_forecast.scenario.registry import make_scenario
from trace_forecast.world import trajectory_file as tf
from trace_forecast.world.model import WorldModel

TASK = "T4"  # road, dt 0.25 s, 31 waypoints per hypothesis; sep.observer applies


@pytest.fixture(scope="module")
def sc():
    return make_scenario(TASK)


def observer_track(sc, t0_s: float) -> np.ndarray:
    """The observer's own states from ``t0_s``: sitting on the observer breaks sep.observer."""
    return sc.observer.states(t0_s + sc.dt_s * np.arange(sc.n_steps + 1))


def write(tmp_path, doc, name="traj.json") -> str:
    p = tmp_path / name
    p.write_text(doc if isinstance(doc, str) else json.dumps(doc))
    return str(p)


def good_doc(sc, n=3, t0=2.0) -> dict:
    tr = observer_track(sc, t0)
    return {"t0_s": t0, "dt_s": sc.dt_s, "trajectories": [tr.tolist()] * n}


def raises(path, field: str, *words: str, task=TASK):
    with pytest.raises(TrajectoryFileError) as e:
        check_file(task, path)
    assert e.value.field == field, str(e.value)
    assert e.value.path == str(path)
    for w in words:
        assert w in e.value.reason, str(e.value)
    return e.value


# --- item 2: t0_s can no longer switch the observer rules off ----------------------------------
@pytest.mark.parametrize("bad", ["NaN", "Infinity", "-Infinity", '"3.0"', "true", "null", "1e999"])
def test_bad_t0_is_an_error_not_a_rule_switch(sc, tmp_path, bad):
    ok = check_file(TASK, write(tmp_path, good_doc(sc)))
    assert all("sep.observer" in v["reasons"] for v in ok)  # the rule bites with a real t0
    text = json.dumps(good_doc(sc)).replace('"t0_s": 2.0', f'"t0_s": {bad}')
    raises(write(tmp_path, text), "t0_s")


def test_missing_t0_is_an_error_unless_given_on_the_command_line(sc, tmp_path):
    doc = good_doc(sc)
    del doc["t0_s"]
    p = write(tmp_path, doc)
    raises(p, "t0_s", "required", "add it")
    out = check_file(TASK, p, t0_s=2.0)
    assert [v["reasons"] for v in out] == [v["reasons"] for v in check_file(TASK, write(
        tmp_path, good_doc(sc), "ref.json"))]  # fmt: skip
    with pytest.raises(TrajectoryFileError, match="--t0"):
        check_file(TASK, p, t0_s=math.nan)


def test_python_api_refuses_a_nan_t0(sc):
    wm = WorldModel(sc)
    batch = observer_track(sc, 2.0)[None]
    assert not wm.check(batch, t0_s=2.0).feasible[0]
    for bad in (math.nan, math.inf, -math.inf, True):
        with pytest.raises(TrajectoryError):
            wm.check(batch, t0_s=bad)
        with pytest.raises(TrajectoryError):
            wm.feasible_mask(batch, t0_s=bad)


# --- dt_s ------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "bad, words",
    [("0.5", ["does not match"]), ("true", ["number"]), ("0", ["greater than 0"]), ("NaN", [])],
)
def test_bad_dt(sc, tmp_path, bad, words):
    text = json.dumps(good_doc(sc)).replace('"dt_s": 0.25', f'"dt_s": {bad}')
    raises(write(tmp_path, text), "dt_s", *words)


def test_missing_dt(sc, tmp_path):
    doc = good_doc(sc)
    del doc["dt_s"]
    raises(write(tmp_path, doc), "dt_s", "required")


# --- rows ------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "value, words",
    [
        ("true", ["number", "true"]),
        ('"1.5"', ["number", "string"]),
        ("null", ["number", "null"]),
        ("NaN", ["finite"]),
        ("-Infinity", ["finite"]),
        ("1e999", ["finite"]),
    ],
)
def test_a_bad_number_is_named_by_its_path(sc, tmp_path, value, words):
    doc = good_doc(sc)
    doc["trajectories"][2] = [list(r) for r in doc["trajectories"][2]]
    doc["trajectories"][2][7][1] = "@@"
    text = json.dumps(doc).replace('"@@"', value)
    raises(write(tmp_path, text), "trajectories[2][7][1]", *words)


@pytest.mark.parametrize(
    "traj, field, words",
    [
        ([[1.0, 2.0]], "trajectories[1]", ["1 row(s)"]),
        ([], "trajectories[1]", ["0 row(s)"]),
        ([[1.0, 2.0], [1.0, 2.0, 3.0]], "trajectories[1][1]", ["3 values"]),
        ([[1.0, 2.0], [1.0, 2.0, 0.0, 0.0]], "trajectories[1][1]", ["row 0 has 2"]),
        ([[1.0, 2.0], 5], "trajectories[1][1]", ["5"]),
        ({"x": 1}, "trajectories[1]", ["object"]),
        ([[[1.0, 2.0]], [[1.0, 2.0]]], "trajectories[1][0]", ["2 or 4 numbers"]),
    ],
)
def test_wrong_shapes(sc, tmp_path, traj, field, words):
    doc = good_doc(sc)
    doc["trajectories"][1] = traj
    raises(write(tmp_path, doc), field, *words)


# --- whole-file problems -----------------------------------------------------------------------
@pytest.mark.parametrize(
    "raw, field, words",
    [
        (b"", "<file>", ["empty"]),
        (b"  \n", "<file>", ["empty"]),
        (b"\x89PNG\r\n\x1a\n\x00\x00\xff\xfe", "<file>", ["not UTF-8"]),
        ('{"t0_s": 0, "dt_s": 0.25, "x": "caf\xe9"}'.encode("latin-1"), "<file>", ["not UTF-8"]),
        (b"[1, 2, 3]", "<root>", ["JSON object"]),
        (b'{"t0_s": 0, "dt_s": 0.25, "x": "\xe2\x82', "<file>", ["0xe2 at offset 32"]),
        (b'{"t0_s": 0, "dt_s": 0.25}', "trajectories", ["required"]),
        (b'{"t0_s": 0, "dt_s": 0.25, "trajectories": 7}', "trajectories", ["list"]),
        (b'{"t0_s": 0, "dt_s": 0.25, "trajectories": [[[0, 0], [1, 0]]', "trajectories", []),
        (b'{"t0_s": 0, "t0_s": NaN, "dt_s": 0.25, "trajectories": []}', "t0_s", ["twice"]),
        (b'{"t0_s": 0, "dt_s": 0.25, "trajectories": []} trailing', "<root>", ["after"]),
        (b'{"t0_s": 0 "dt_s": 0.25}', "<root>", ["line 1"]),
        (b'{"t0_s": ' + b"1" * 5000 + b', "dt_s": 0.25, "trajectories": []}', "t0_s", ["digits"]),
        (b'{"dt_s": 0.25, "trajectories": [[[0, ' + b"9" * 5000 + b"]]]}", "trajectories[0]", []),
    ],
)
def test_whole_file_problems(tmp_path, raw, field, words):
    p = tmp_path / "f.json"
    p.write_bytes(raw)
    raises(str(p), field, *words)


def test_missing_file(tmp_path):
    raises(str(tmp_path / "nope.json"), "<file>", "cannot read")


def test_extra_keys_and_late_header_and_bom(sc, tmp_path):
    """``propose`` output (extra keys) is a FILE; the header may follow the trajectories."""
    doc = good_doc(sc)
    ref = check_file(TASK, write(tmp_path, doc, "ref.json"))
    late = {"trajectories": doc["trajectories"], "usage": {"calls": 1}, "dt_s": 0.25, "t0_s": 2.0}
    assert check_file(TASK, write(tmp_path, late)) == ref
    p = tmp_path / "bom.json"
    p.write_bytes(b"\xef\xbb\xbf" + json.dumps(doc).encode())
    assert check_file(TASK, str(p)) == ref
    assert check_file(TASK, write(tmp_path, {"t0_s": 0, "dt_s": 0.25, "trajectories": []})) == []


def test_streaming_matches_in_memory(sc, tmp_path, monkeypatch):
    """Tiny read chunks and batches (every value cut by a chunk edge somewhere, ragged shapes
    interleaved) give exactly the verdicts of one in-memory check per shape."""
    from trace_forecast.sim.episode import make_episode

    rng = np.random.default_rng(0)
    bases = [observer_track(sc, 2.0), make_episode(sc, 0).target[8 : 8 + sc.n_steps + 1]]
    trajs = []
    for i in range(40):
        t = bases[i % 4 == 0] + rng.normal(0, 0.5, bases[0].shape) * (i % 3 == 1)
        t = t[: 5 + i % 7]
        trajs.append((t[:, :2] if i % 2 else t).tolist())
    doc = {"t0_s": 2.0, "dt_s": 0.25, "trajectories": trajs}
    p = write(tmp_path, doc)
    wm = WorldModel(sc)
    expect = [wm.check(np.asarray(t)[None], t0_s=2.0).to_json()[0] for t in trajs]
    monkeypatch.setattr(tf, "READ_CHUNK_BYTES", 7)
    _, batches = tf.iter_batches(p, max_rows=13)
    got = {}
    for b in batches:
        assert b.array.shape[0] * b.array.shape[1] <= 13 + b.array.shape[1]
        got.update(zip(b.index.tolist(), wm.check(b.array, t0_s=2.0).to_json(), strict=True))
    assert [got[i] for i in range(len(trajs))] == expect
    assert check_file(TASK, p) == expect
    assert any(not v["feasible"] for v in expect) and any(v["feasible"] for v in expect)


def test_round_trip_writer(sc, tmp_path):
    a = observer_track(sc, 1.0)[None].repeat(2, 0)
    p = tmp_path / "w.json"
    tf.write_trajectory_file(p, 1.0, sc.dt_s, a, task=sc.id)
    header, arrays = tf.read_trajectory_file(p)
    assert header.t0_s == 1.0 and header.dt_s == sc.dt_s
    assert np.array_equal(np.stack(arrays), a)  # bit-exact: repr round-trips float64


# --- the command line: one line, exit code 3, --json identical to json.dumps --------------------
def _cli(*args: str) -> subprocess.CompletedProcess:
    code = "import sys; from trace_forecast.cli.main import main; sys.argv[0] = 'tf'; main()"
    return subprocess.run(
        [sys.executable, "-c", code, *args], capture_output=True, text=True, timeout=300
    )


def test_cli_errors_are_one_line_with_exit_code_3(sc, tmp_path):
    p = tmp_path / "[weird]" / "bin.json"
    p.parent.mkdir()
    p.write_bytes(bytes(range(256)))
    res = _cli("check", TASK, str(p), "--json")
    assert res.returncode == 3, res.stderr
    assert res.stdout == ""
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in res.stderr
    assert lines[0].startswith("error: ") and "[weird]" in lines[0] and "not UTF-8" in lines[0]
    good = write(tmp_path, good_doc(sc, n=5))
    res = _cli("check", TASK, good, "--json")
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == json.dumps(check_file(TASK, good))
    assert json.loads(res.stdout)[0]["reasons"]  # sep.observer at least


def test_check_verdicts_is_one_verdict_in_file_order(sc, tmp_path):
    doc = good_doc(sc, n=2)
    far = (observer_track(sc, 2.0) + np.array([0.0, -3.5, 0.0, 0.0])).tolist()
    doc["trajectories"].insert(1, [r[:2] for r in far])
    v = check_verdicts(TASK, write(tmp_path, doc))
    assert len(v) == 3 and v.feasible.dtype == bool
    assert [("sep.observer" in r) for r in v.reasons] == [True, False, True]
