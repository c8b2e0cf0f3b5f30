"""``trace-forecast traffic FILE.xml``: the world model's verdict on every recorded vehicle."""

from __future__ import annotations

import json
import logging
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from trace_forecast.world.traffic import MIN_STEPS, draw_worst, judge_traffic

DATA = Path(__file__).parent / "data" / "commonroad"
FILES = sorted(DATA.glob("*.xml"))
# Rejections after smoothing, each explained in docs/real-traffic.md ("Rejections"): a recorded
# NGSIM queue whose boxes overlap (a data defect). Peachtree 605's left turn through the box,
# rejected as road.wrong_way before junction lanelets were undirected, is accepted
# (tests/test_junction_lanes.py).
EXPECTED_REJECTED = {
    "USA_Lanker-1_1_T-1.xml": {1247: "sep.agent", 1266: "sep.agent"},
    "USA_Peach-4_8_T-1.xml": {},
    "USA_US101-4_1_T-1.xml": {},
}


@pytest.fixture(scope="module", params=FILES, ids=lambda p: p.stem)
def judged(request):
    return request.param, judge_traffic(request.param), judge_traffic(request.param, raw=True)


def test_contract_and_verdicts(judged):
    path, res, raw = judged
    assert set(res) == {"file", "dt_s", "vehicles", "accepted_share"}
    assert res["file"] == path.name and res["dt_s"] == pytest.approx(0.1)
    for r in res["vehicles"]:
        assert set(r) == {"id", "type", "steps", "feasible", "reasons", "first_violation_step"}
        assert (r["first_violation_step"] == -1) == bool(r["feasible"]) == (not r["reasons"])
    rejected = {r["id"]: r for r in res["vehicles"] if r["feasible"] is False}
    expected = EXPECTED_REJECTED[path.name]
    assert set(rejected) == set(expected)
    for vid, reason in expected.items():
        assert rejected[vid]["reasons"] == [reason]
    counted = [r for r in res["vehicles"] if r["steps"] >= MIN_STEPS]
    assert res["accepted_share"] == pytest.approx(
        sum(r["feasible"] for r in counted) / len(counted)
    )
    # Judged raw, the noise makes the world model reject real drivers.
    assert raw["accepted_share"] <= res["accepted_share"]
    if path.name != "USA_US101-4_1_T-1.xml":
        assert raw["accepted_share"] < 0.6
        assert any(
            c.startswith("kin.") for r in raw["vehicles"] if not r["feasible"] for c in r["reasons"]
        )


def test_cli_json_table_and_plot(tmp_path):
    path = DATA / "USA_Peach-4_8_T-1.xml"
    base = [sys.executable, "-c", "from trace_forecast.cli.main import main; main()", "traffic"]
    res = subprocess.run([*base, str(path), "--json"], capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr
    d = json.loads(res.stdout)
    assert d["file"] == path.name and len(d["vehicles"]) == 9
    png = tmp_path / "worst.png"
    res = subprocess.run(  # raw tracks: the noise gives rejections to list and draw
        [*base, str(path), "--raw", "--plot", str(png)], capture_output=True, text=True, timeout=600
    )
    assert res.returncode == 0, res.stderr
    assert "605" in res.stdout and "kin.heading" in res.stdout and "accepted" in res.stdout
    assert png.stat().st_size > 10_000 and png.read_bytes()[:4] == b"\x89PNG"
    res = subprocess.run([*base, str(tmp_path / "x.yaml")], capture_output=True, text=True)
    assert res.returncode == 3 and "CommonRoad" in res.stderr and "Traceback" not in res.stderr


def _only_vehicle(tmp_path: Path, keep: int) -> Path:
    """Peachtree with one recorded vehicle left (its planning problem's ego stays)."""
    tree = ET.parse(DATA / "USA_Peach-4_8_T-1.xml")
    root = tree.getroot()
    for o in root.findall("dynamicObstacle"):
        if o.get("id") != str(keep):
            root.remove(o)
    out = tmp_path / f"only_{keep}.xml"
    tree.write(out)
    return out


def test_nothing_judged_gives_a_null_share_in_strict_json(tmp_path):
    # A file's only vehicle is not judged (only the ego's guessed path could observe it), so
    # nothing counts: the share is undefined, null, and the JSON is strict (it was NaN).
    (lone,) = (res := judge_traffic(_only_vehicle(tmp_path, 560)))["vehicles"]
    assert lone["steps"] >= MIN_STEPS and lone["feasible"] is None
    assert res["accepted_share"] is None
    short = _only_vehicle(tmp_path, 507)
    base = [sys.executable, "-c", "from trace_forecast.cli.main import main; main()", "traffic"]
    res = subprocess.run([*base, str(short), "--json"], capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr

    def no_constants(c: str):
        raise AssertionError(f"not strict JSON: {c}")

    out = json.loads(res.stdout, parse_constant=no_constants)
    assert out["accepted_share"] is None and out["vehicles"][0]["feasible"] is None


def test_a_plot_with_nothing_rejected_names_no_default_target(tmp_path, monkeypatch, caplog):
    """With no rejection the plot draws the map alone: it picks no target, so says none."""
    from trace_forecast.scenario import commonroad

    path = DATA / "USA_Peach-4_8_T-1.xml"
    res = judge_traffic(path)
    assert not [r for r in res["vehicles"] if r["feasible"] is False]
    monkeypatch.setattr(commonroad, "_ANNOUNCED", set())
    caplog.set_level(logging.WARNING, logger="trace_forecast.scenario.commonroad")
    png = draw_worst(path, res, tmp_path / "map.png")
    assert png.read_bytes()[:4] == b"\x89PNG"
    assert "chosen by default" not in caplog.text
