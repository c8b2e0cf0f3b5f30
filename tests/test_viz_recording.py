"""Rerun and MCAP recordings of a run: read back with rerun's and mcap's own readers, every entity
counted against run.json; no secret or machine path inside; the extras stay optional."""

from __future__ import annotations

import io
import json
import os
import subprocess
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest

rr = pytest.importorskip("rerun")
mcap_reader = pytest.importorskip("mcap.reader")
import pyarrow as pa  # noqa: E402  (comes with rerun-sdk)
import pyarrow.compute as pc  # noqa: E402

from trace_forecast import make_scenario  # noqa: E402
from trace_forecast.bench.single import run_episode  # noqa: E402

SECRET = "sk-recording-test-secret-0123456789"
TASK = "T2"


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """One T2 TRACE episode recorded to both formats (with a fake API key in the environment)."""
    d = tmp_path_factory.mktemp("rec")
    old = os.environ.get("OPENAI_API_KEY")
    os.environ["OPENAI_API_KEY"] = SECRET
    try:
        summary = run_episode(
            TASK, seed=0, out=d / "run", figures=False, rerun=d / "t2.rrd", mcap=d / "t2.mcap"
        )
    finally:
        if old is None:
            os.environ.pop("OPENAI_API_KEY")
        else:
            os.environ["OPENAI_API_KEY"] = old
    run = json.loads((d / "run" / "run.json").read_text())
    assert summary["recordings"] == {"rerun": str(d / "t2.rrd"), "mcap": str(d / "t2.mcap")}
    return d, run


# --- readers ---------------------------------------------------------------------------------------
def _instances(batch: pa.RecordBatch) -> list[int]:
    """Per row, the number of instances of the entity's main component."""
    for name in batch.schema.names:
        if name.endswith((":strips", ":positions", ":vectors")):
            return pc.list_value_length(batch.column(name)).to_pylist()
    if any(n.endswith(":scalars") or n.endswith(":text") for n in batch.schema.names):
        return [1] * batch.num_rows
    raise AssertionError(f"no geometry column in {batch.schema.names}")


def read_rrd(path: Path) -> dict[str, dict[float | None, dict]]:
    """``{entity: {t_s or None: {"n": items, "props": {...}, "value": x}}}`` from rerun's reader."""
    out: dict[str, dict] = defaultdict(dict)
    for ch in rr.chunk.RrdReader(path).stream():
        if ch.entity_path.startswith("/__") or ch.entity_path in ("/", "/run"):
            continue
        b = ch.to_record_batch()
        times = (
            [None] * b.num_rows
            if ch.is_static
            else [t.total_seconds() for t in b.column("sim_time").to_pylist()]
        )
        counts = _instances(b)
        for i, t in enumerate(times):
            cell = {"n": counts[i], "props": {}}
            for name in ("verdict", "reasons"):
                if name in b.schema.names:
                    cell["props"][name] = b.column(name)[i].as_py()
            if "Scalars:scalars" in b.schema.names:
                cell["value"] = b.column("Scalars:scalars")[i].as_py()[0]
            out[ch.entity_path[1:]][t] = cell
    return out


def read_mcap(path: Path) -> tuple[dict[str, dict], dict[str, str]]:
    """``{topic: {t_s: message}}`` and ``{topic: schema name}`` from mcap's reader."""
    msgs: dict[str, dict] = defaultdict(dict)
    schemas = {}
    with open(path, "rb") as f:
        for schema, channel, m in mcap_reader.make_reader(f).iter_messages():
            schemas[channel.topic] = schema.name
            assert schema.encoding == "jsonschema" and channel.message_encoding == "json"
            msgs[channel.topic[1:]][m.log_time / 1e9] = json.loads(m.data)
    return msgs, schemas


def _meta(entity: dict) -> dict[str, str]:
    return {kv["key"]: kv["value"] for kv in entity["metadata"]}


# --- what every recording must hold ---------------------------------------------------------------
def expected(run: dict) -> dict[tuple[str, float], int]:
    """(entity, update time) → item count, from run.json alone."""
    out = {}
    for h in run["hypotheses"]:
        t = float(h["t0_s"])
        out[("forecast/output", t)] = len(h["trajectories"])
        out[("forecast/true_future", t)] = 1
        out[("forecast/estimate/position", t)] = 1
        for lv in h["tree"]:
            for kind in ("proposals", "counterfactuals"):
                kept = lv[f"{kind}_kept"]
                out[(f"forecast/L{lv['level']}/{kind}/kept", t)] = kept
                out[(f"forecast/L{lv['level']}/{kind}/rejected", t)] = lv[kind] - kept
    for u in run["updates"]:
        out[("forecast/groundtruth_sample", float(u["t0_s"]))] = min(200, u["gt_size"])
    return out


def test_tree_counts_are_the_strategys_own(recorded):
    """The tap saw exactly the batches TRACE counted: its generated / rejected columns."""
    from trace_forecast.reasoning.trace import TRACE

    _, run = recorded
    sc = make_scenario(TASK)
    trace = TRACE(None, None, None)
    _, calls, k = trace.plan(sc)
    root_k = trace._k(sc, 0, k)  # the root asks whole-horizon forecasts (issue 12)
    for u, h in zip(run["updates"], run["hypotheses"], strict=True):
        gen = sum(lv["proposals"] + lv["counterfactuals"] for lv in h["tree"])
        assert [lv["level"] for lv in h["tree"]] == [1, 2, 3]
        # Beyond the tree's batches, F checked the root's answers' first segments again, the
        # lead's fan, the tree exploration's partial trajectories and the re-timings: TRACE says how many, and they
        # close the count.
        ex = h["extra"]
        assert ex["root_full"] == h["tree"][0]["proposals"] == calls[0] * root_k
        assert trace.explore == 0 and "explore_checked" not in ex  # the tree replaced it
        assert ex["tree_checked"] == trace.tree_levels * (trace.tree // trace.tree_levels)
        fan = ex["lead_fan_checked"]
        assert 0 < fan <= trace.lead_fan_top * (7 * 7 - 1)  # the default 7 x 7 fan, centre left out
        assert ex["retime_checked"] == trace.retime
        checked = ex["root_full"] + fan + ex["tree_checked"] + ex["retime_checked"]
        assert gen + checked == u["generated"]
        # Rejected: the tree's, the exploration's, and at most every root answer's prefix and
        # every fan member again.
        kept = sum(lv["proposals_kept"] + lv["counterfactuals_kept"] for lv in h["tree"])
        low = gen - kept + ex["tree_rejected"]
        low += ex["retime_checked"] - ex["retimed"]
        assert low <= u["rejected"] <= low + ex["root_full"] + fan
        assert all(lv["counterfactuals"] > 0 for lv in h["tree"])  # TRACE runs its critic
        # Level l holds the generator's calls_l × k children, the critic K per child.
        assert [lv["proposals"] for lv in h["tree"]][1:] == [c * k for c in calls][1:]
        ks = {lv["counterfactuals"] / lv["proposals"] for lv in h["tree"]}
        assert len(ks) == 1 and ks.pop() > 1
        assert u["calls"] == sum(calls)


def test_rerun_file_holds_every_entity_with_run_json_counts(recorded):
    d, run = recorded
    got = read_rrd(d / "t2.rrd")
    for (path, t), n in expected(run).items():
        assert got[path][t]["n"] == n, (path, t)
    sc = make_scenario(TASK)
    assert got["map/obstacles"][None]["n"] == sum(1 + len(p.interiors) for p in sc.obstacles)
    assert got["map/restricted"][None]["n"] == len(sc.restricted)
    assert got["map/lanes/centerlines"][None]["n"] == len(sc.lanes) > 0
    assert got["map/lanes/direction"][None]["n"] >= len(sc.lanes)
    obs = run["episode"]["observations"]
    assert got["observations"][max(o["t_s"] for o in obs)]["n"] == len(obs)
    assert len(got["agents/target/footprint"]) == len(got["agents/observer/path"]) > 10
    prev_kept = 0  # TRACE re-checks the previous update's feasible outputs (none before M1)
    for h, u in zip(run["hypotheses"], run["updates"], strict=True):
        t = float(h["t0_s"])
        pk, pr = (got[f"forecast/pruned_previous/{x}"][t]["n"] for x in ("kept", "rejected"))
        assert (pk + pr, pr) == (prev_kept, u["pruned"])
        prev_kept = sum(h["feasible"])
        verdicts = ["feasible" if f else "rejected" for f in h["feasible"]]
        assert got["forecast/output"][t]["props"]["verdict"] == verdicts
        rej = got["forecast/L3/proposals/rejected"][t]["props"]
        assert rej["verdict"] == ["rejected"] * len(rej["verdict"])
        assert all(
            r and r != "feasible" for r in rej["reasons"]
        )  # reason codes, e.g. map.collision
        assert got["metrics/coverage"][t]["value"] == pytest.approx(u["coverage"])
        assert got["metrics/invalid_pct"][t]["value"] == pytest.approx(100 * u["invalid_fraction"])
        assert got["metrics/calls"][t]["value"] == u["calls"]
        assert got["metrics/tokens"][t]["value"] == u["tokens"]


def test_mcap_file_holds_every_entity_with_run_json_counts(recorded):
    d, run = recorded
    msgs, schemas = read_mcap(d / "t2.mcap")
    for (path, t), n in expected(run).items():
        m = msgs[path][t]
        assert schemas["/" + path] == "foxglove.SceneUpdate"
        assert m["deletions"] == [
            {"timestamp": m["deletions"][0]["timestamp"], "type": 1, "id": ""}
        ]
        assert len(m["entities"]) == n, (path, t)
    for h in run["hypotheses"]:
        t = float(h["t0_s"])
        out = msgs["forecast/output"][t]["entities"]
        assert [_meta(e)["verdict"] == "feasible" for e in out] == h["feasible"]
        pts = [[p["x"], p["y"]] for p in out[0]["lines"][0]["points"]]
        np.testing.assert_allclose(pts, np.asarray(h["trajectories"][0])[:, :2], atol=2e-3)
        rej = msgs["forecast/L2/counterfactuals/rejected"][t]["entities"]
        assert all(_meta(e)["reasons"] not in ("", "feasible") for e in rej)
        assert all(_meta(e)["level"] == "2" for e in rej)
    assert schemas["/metrics/coverage"] == "trace_forecast.Scalar"
    assert schemas["/forecast/rationale"] == "foxglove.Log"
    cov = [msgs["metrics/coverage"][float(u["t0_s"])]["value"] for u in run["updates"]]
    assert cov == pytest.approx([u["coverage"] for u in run["updates"]])
    sc = make_scenario(TASK)
    assert len(msgs["map/restricted"][0.0]["entities"]) == len(sc.restricted)
    assert len(msgs["map/lanes/direction"][0.0]["entities"]) >= len(sc.lanes)


def _decoded_mcap(path: Path) -> bytes:
    """Every record of the file, chunks decompressed (what a grep of the raw zstd would miss)."""
    from mcap.stream_reader import StreamReader

    parts = []
    with open(path, "rb") as f:
        for rec in StreamReader(f, emit_chunks=False).records:
            parts.append(repr(rec).encode())
            parts += [v for v in vars(rec).values() if isinstance(v, bytes)]
    return b"\n".join(parts)


def _decoded_rrd(path: Path) -> bytes:
    """Every chunk as uncompressed Arrow IPC, plus the store entries' ids."""
    parts = [repr(s).encode() for s in rr.chunk.RrdReader(path).recordings()]
    for ch in rr.chunk.RrdReader(path).stream():
        b = ch.to_record_batch()
        sink = io.BytesIO()
        with pa.ipc.new_stream(sink, b.schema) as w:
            w.write_batch(b)
        parts.append(sink.getvalue())
    return b"\n".join(parts)


def test_recordings_hold_no_secret_and_no_machine_path(recorded):
    d, _ = recorded
    needles = {
        SECRET,
        str(Path.home()),
        os.getcwd(),
        str(d),
        str(d.parent),
        sys.prefix,
        os.environ.get("TMPDIR", "/tmp"),
    }
    for f, decoded in ((d / "t2.rrd", _decoded_rrd), (d / "t2.mcap", _decoded_mcap)):
        blobs = [f.read_bytes(), decoded(f)]
        assert len(blobs[1]) > len(blobs[0]) / 4  # the decoding found the data
        for needle in needles:
            for blob in blobs:
                assert needle.encode() not in blob, (f.name, needle)


def test_tap_changes_nothing_in_the_run():
    """A kept (tapped) run scores exactly like a plain one."""
    from trace_forecast.bench.episode import run_method_episode

    a = run_method_episode(TASK, "trace", 1, n_updates=2).rows
    b = run_method_episode(TASK, "trace", 1, n_updates=2, keep=True)
    assert len(b.records) == 2 and all(r.events for r in b.records)
    drop = {"seconds", "own_seconds", "gt_seconds"}
    assert [{k: v for k, v in r.items() if k not in drop} for r in a] == [
        {k: v for k, v in r.items() if k not in drop} for r in b.rows
    ]


def test_bench_records_the_chosen_run(tmp_path):
    from trace_forecast.bench.context import RunContext
    from trace_forecast.bench.runner import BenchConfig, run_bench
    from trace_forecast.bench.store import ResultStore
    from trace_forecast.viz.recording import request_recording

    sid = make_scenario(TASK).id
    context = RunContext(record=request_recording(sid, "trace", 1, mcap=tmp_path / "b.mcap"))
    cfg = BenchConfig(
        tasks=(TASK,),
        methods=("cv", "trace"),
        runs=2,
        workers=1,
        updates=1,
        out=str(tmp_path / "bench"),
        figures=False,
    )
    run_bench(cfg, progress=False, report=False, context=context)
    msgs, _ = read_mcap(tmp_path / "b.mcap")
    rows = [
        r
        for r in ResultStore(tmp_path / "bench" / "results.sqlite").rows()
        if r["method"] == "trace" and r["run"] == 1
    ]
    assert len(rows) == 1 and set(msgs["forecast/output"]) == {rows[0]["t0_s"]}
    assert len(msgs["forecast/output"][rows[0]["t0_s"]]["entities"]) == rows[0]["n_out"]
    assert not (tmp_path / "b.rrd").exists()


# --- the extras stay optional ---------------------------------------------------------------------
_BLOCK = """
import sys, importlib.abc
class Block(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path, target=None):
        if name.split('.')[0] in {BLOCKED!r}:
            raise ImportError('blocked for the test: ' + name)
sys.meta_path.insert(0, Block())
sys.argv = ['trace-forecast'] + {ARGS!r}
import trace_forecast.bench.single as single
real = single.ground_truths
def spy(*a, **k):  # the first computation a run makes: it must not be reached
    open({MARK!r}, 'w').close()
    return real(*a, **k)
single.ground_truths = spy
from trace_forecast.cli.main import main
main()
"""


@pytest.mark.parametrize(
    ("flag", "module", "extra"), [("--rerun", "rerun", "rerun"), ("--mcap", "mcap", "foxglove")]
)
def test_flag_without_its_extra_fails_at_once(tmp_path, flag, module, extra):
    out = tmp_path / "run"
    args = ["run", TASK, "--out", str(out), flag, str(tmp_path / "x.file")]
    mark = tmp_path / "computed"
    code = _BLOCK.replace("{BLOCKED!r}", repr({module})).replace("{ARGS!r}", repr(args))
    code = code.replace("{MARK!r}", repr(str(mark)))
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert p.returncode == 5, p.stderr
    assert f"pip install 'trace-forecast[{extra}]'" in p.stderr
    assert not out.exists() and not mark.exists()  # failed before computing anything


def test_bench_record_flag_is_checked_before_the_bench(tmp_path, capsys, monkeypatch):
    from trace_forecast.cli.main import main

    base = ["trace-forecast", "bench", "--tasks", TASK, "--runs", "2", "--out", str(tmp_path / "b")]
    for extra, msg in (
        (["--record", "T2:trace:5", "--mcap", "x.mcap"], "not one of this bench's runs"),
        (["--record", "T2:giot-x:0", "--mcap", "x.mcap"], "not one of this bench's runs"),
        (["--record", "T2-trace-0", "--mcap", "x.mcap"], "expected TASK:METHOD:RUN"),
        (["--record", "T2:trace:0"], "give --rerun"),
        (["--mcap", "x.mcap"], "name it with --record"),
    ):
        monkeypatch.setattr(sys, "argv", base + extra)
        with pytest.raises(SystemExit) as e:
            main()
        assert e.value.code == 3, extra
        assert msg in capsys.readouterr().err, extra
        assert not (tmp_path / "b").exists()  # refused before the bench made its folder


def test_core_import_needs_neither_extra():
    code = (
        "import sys, trace_forecast, trace_forecast.viz.recording, trace_forecast.bench.single, "
        "trace_forecast.bench.episode, trace_forecast.cli.main\n"
        "bad = sorted(m for m in sys.modules if m.split('.')[0] in {'rerun', 'mcap', 'foxglove'})\n"
        "assert not bad, bad"
    )
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr


def test_both_files_read_back_to_the_same_shapes(recorded, tmp_path):
    """viz.readback (the docs' pictures) finds the same geometry in both formats at every update."""
    from collections import Counter

    from trace_forecast.viz.readback import draw_readback, read_mcap, read_rrd

    d, run = recorded
    for h in run["hypotheses"]:
        t = float(h["t0_s"])
        a = Counter(s.path.lstrip("/") for s in read_rrd(d / "t2.rrd", t))
        b = Counter(s.path.lstrip("/") for s in read_mcap(d / "t2.mcap", t))
        assert a == b
        assert a["forecast/output"] == len(h["trajectories"])
    out = draw_readback(d / "t2.mcap", 18.0, tmp_path / "x.png", skip=("forecast/L",))
    assert out.read_bytes()[:4] == b"\x89PNG"


def test_the_tap_keeps_fast_path_batches_as_checks_without_consuming_a_call():
    from trace_forecast.viz.recording import Tap
    from trace_forecast.world import WorldModel
    from trace_forecast.world.synthetic import base_spec, make

    sc = make(base_spec("road"))
    tap = Tap()
    world = tap.world(WorldModel(sc))
    x = np.linspace(100.0, 110.0, 5)
    good = np.stack([x, np.full(5, 100.0), np.zeros(5), np.full(5, 10.0)], -1)[None]
    bad = good.copy()
    bad[0, :, 0] += 200.0  # off the map
    batch = np.concatenate([good, bad])
    tap._last = "proposer"  # a generator call is pending
    ok, first = world.feasible_mask(batch, 0.0)
    assert ok.tolist() == [True, False] and first[0] == -1 and first[1] >= 0
    world.check(batch, 0.0)
    ev = tap.take()
    assert [e.kind for e in ev] == ["check", "proposal"]
    assert ev[0].feasible.tolist() == [True, False] and ev[0].reasons == ((), ())
    assert ev[1].reasons[0] == () and "map.offroad" in ev[1].reasons[1]
