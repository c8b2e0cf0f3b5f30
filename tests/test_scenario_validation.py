"""Scenarios that cannot work are refused at load with one ScenarioError(path, field, fix)
(issue 11, items 6 and 7): strict types, finite numbers, duplicate keys, every behaviour's
parameters, a bounded grid, UTF-8, and a target that can start where it is placed."""

from __future__ import annotations

import copy
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from trace_forecast.errors import ScenarioError
from trace_forecast.scenario.registry import make_scenario
from trace_forecast.scenario.schema import MAX_HORIZON_STEPS

BUILTIN = Path(__file__).parents[1] / "src/trace_forecast/scenario/builtin"
T1 = BUILTIN / "T1-head-on-v1.yaml"
T1_TEXT = T1.read_text()
T1_DATA = yaml.safe_load(T1_TEXT)


def write(tmp_path: Path, data: dict | str | bytes, name: str = "s.yaml") -> Path:
    p = tmp_path / name
    if isinstance(data, bytes):
        p.write_bytes(data)
    else:
        p.write_text(data if isinstance(data, str) else yaml.safe_dump(data))
    return p


def refused(path: Path, field: str, *words: str) -> ScenarioError:
    with pytest.raises(ScenarioError) as e:
        make_scenario(path)
    assert e.value.path == str(path)
    assert e.value.field == field, str(e.value)
    for w in words:
        assert w in e.value.reason, str(e.value)
    return e.value


def edited(**paths) -> dict:
    """T1 with ``a__b__c=value`` set (``__`` separates keys; digits index lists)."""
    d = copy.deepcopy(T1_DATA)
    for dotted, v in paths.items():
        keys = [int(k) if k.isdigit() else k for k in dotted.split("__")]
        node = d
        for k in keys[:-1]:
            node = node[k]
        node[keys[-1]] = v
    return d


def test_builtins_and_example_still_load():
    for p in [*BUILTIN.glob("*.yaml"), Path(__file__).parents[1] / "examples/pond-overtaking.yaml"]:
        assert make_scenario(p).n_steps >= 1


# --- item 6: strict, finite types -------------------------------------------------------------
@pytest.mark.parametrize(
    "text_from, text_to, field, words",
    [
        ("dt_s: 2.0", "dt_s: true", "dt_s", ["valid number", "True"]),
        ("horizon_s: 60.0", "horizon_s: '60'", "horizon_s", ["valid number", "'60'"]),
        ("max_speed_mps: 1.029", "max_speed_mps: .inf", "target.limits.max_speed_mps", ["finite"]),
        ("initial: {x: 230.0", "initial: {x: .nan", "target.initial.x", ["finite"]),
        ("weight: 0.07\n      rare: true", "weight: 0.07\n      rare: yes please",
         "target.behaviours[3].rare", ["boolean"]),
        ("n_updates: 5", "n_updates: 5.0", "observation.n_updates", ["integer"]),
    ],
)  # fmt: skip
def test_strict_types(tmp_path, text_from, text_to, field, words):
    assert text_from in T1_TEXT
    refused(write(tmp_path, T1_TEXT.replace(text_from, text_to, 1)), field, *words)


def test_duplicate_key_is_refused_with_its_line(tmp_path):
    text = T1_TEXT.replace("horizon_s: 60.0\n", "horizon_s: 60.0\ndt_s: 1.0\n", 1)
    line = text.splitlines().index("dt_s: 1.0") + 1
    first = text.splitlines().index("dt_s: 2.0") + 1
    e = refused(write(tmp_path, text), f"line {line}, column 1", "duplicate key 'dt_s'")
    assert f"first set on line {first}" in e.reason and "remove one" in e.reason
    nested = T1_TEXT.replace("max_accel_mps2: 0.15,", "max_accel_mps2: 0.15, max_accel_mps2: 9,")
    row = next(i for i, t in enumerate(nested.splitlines(), 1) if "max_accel_mps2: 9" in t)
    col = nested.splitlines()[row - 1].index("max_accel_mps2: 9") + 1
    e = refused(write(tmp_path, nested), f"line {row}, column {col}", "duplicate key")
    assert f"first set on line {row}" in e.reason


def test_lattice_levels_are_fractions_of_the_limits(tmp_path):
    d = edited(evaluation__lattice__accel_levels=[-1.0, 0.0, 1.5])
    refused(write(tmp_path, d), "evaluation.lattice.accel_levels[2]", "less than or equal to 1")
    d = edited(evaluation__lattice__curvature_levels=[])
    refused(write(tmp_path, d), "evaluation.lattice.curvature_levels", "at least 1")


def test_initial_speed_above_the_limit(tmp_path):
    d = edited(target__initial__speed_mps=1.5)
    refused(write(tmp_path, d), "target.initial.speed_mps", "1.5 m/s", "outside the limits")


# --- item 6: every behaviour's parameters, at load --------------------------------------------
@pytest.mark.parametrize("which", range(len(T1_DATA["target"]["behaviours"])))
def test_a_typo_in_any_behaviour_is_caught_at_load(tmp_path, which):
    d = copy.deepcopy(T1_DATA)
    d["target"]["behaviours"][which]["params"]["time_jiter_s"] = 3
    refused(
        write(tmp_path, d),
        f"target.behaviours[{which}].params.time_jiter_s",
        "unknown policy parameter",
        "time_jitter_s",
    )


@pytest.mark.parametrize(
    "params, field, words",
    [
        ({"speed": [[0, "fast"]]}, "speed[0][1]", ["valid number"]),
        ({"speed": [[0, 0.9], [0, 0.5]]}, "speed", ["strictly increasing"]),
        ({"speed": []}, "speed", ["at least 1"]),
        ({"heading": [[0, float("nan")]]}, "heading[0][1]", ["finite"]),
        ({"mode": "path"}, "", ["needs a 'path'"]),
        ({"mode": "drift"}, "mode", ["'heading' or 'path'"]),
        ({"mode": "heading", "path": [[0, 0], [1, 1]]}, "", ["ignores path"]),
        ({"lane": "nowhere"}, "lane", ["no lane 'nowhere'"]),
        ({"time_jitter_s": -1}, "time_jitter_s", ["greater than or equal to 0"]),
        ({"accel_mps2": True}, "accel_mps2", ["valid number"]),
    ],
)
def test_bad_policy_parameters(tmp_path, params, field, words):
    d = copy.deepcopy(T1_DATA)
    d["target"]["behaviours"][4]["params"] = params
    where = "target.behaviours[4].params" + (f".{field}" if field else "")
    refused(write(tmp_path, d), where, *words)


# --- item 6: where the target starts ----------------------------------------------------------
@pytest.mark.parametrize(
    "x, y, words",
    [
        (62.0, 172.0, ["touches map.obstacles[0]"]),  # on the west fountain
        (150.0, 48.0, ["touches map.restricted[1]"]),  # in the south spray zone
        (4.0, 4.0, ["not inside map.navigable"]),  # on land
        (6.5, 100.0, ["not inside map.navigable"]),  # the bow (0.9 m ahead) over the shore
    ],
)
def test_a_target_that_cannot_start_there_is_refused(tmp_path, x, y, words):
    d = edited(target__initial__x=x, target__initial__y=y, target__initial_jitter=None)
    refused(write(tmp_path, d), "target.initial", *words, "move target.initial")


def test_the_jitter_box_is_checked_too(tmp_path):
    # 8 m west of the shore: the nominal start is fine, a 3 m x-jitter is fine, 9 m is not.
    x0 = 6.0 + 8.0 + 0.9  # shore at x ~ 6 near y = 100; half the footprint length 0.9
    ok = edited(target__initial__x=x0, target__initial__heading_deg=0.0)
    make_scenario(write(tmp_path, ok))
    bad = edited(target__initial__x=x0, target__initial__heading_deg=0.0)
    bad["target"]["initial_jitter"]["x"] = 9.0
    refused(write(tmp_path, bad), "target.initial", "jittered", "shrink initial_jitter")


# --- item 7: a bounded grid and readable text ---------------------------------------------------
def test_a_huge_horizon_is_refused_before_allocating(tmp_path):
    refused(write(tmp_path, edited(horizon_s=1e9)), "horizon_s", str(MAX_HORIZON_STEPS))
    refused(write(tmp_path, edited(horizon_s=2.0 * (MAX_HORIZON_STEPS + 1))), "horizon_s")
    make_scenario(write(tmp_path, edited(horizon_s=2.0 * MAX_HORIZON_STEPS)))  # at the limit
    refused(write(tmp_path, edited(observation__max_interval_s=1e9)), "observation", "episode")
    refused(write(tmp_path, edited(observation__n_updates=10**6)), "observation.n_updates")


@pytest.mark.parametrize(
    "raw, field, words",
    [
        (
            T1_TEXT.replace("name: lake", "name: l\u00e4ke").encode("latin-1"),
            f"line {T1_TEXT[: T1_TEXT.index('name: lake')].count(chr(10)) + 1}",
            ["0xe4"],
        ),
        (bytes(range(256)), "line 2", ["not UTF-8", "offset 128"]),  # b"\n" is byte 10
        (b"", "<file>", ["empty"]),
        (b"\x00\x01\x02", "<yaml>", ["not valid YAML"]),
        (b"- 1\n- 2\n", "<root>", ["mapping"]),
        (T1_TEXT.replace("dt_s: 2.0", "dt_s: " + "2" * 5000).encode(), "<yaml>", ["digits"]),
        (T1_TEXT.replace("id: T1-head-on-v1", "id: 2001-13-45").encode(), "<yaml>", ["month"]),
    ],
)
def test_unreadable_files(tmp_path, raw, field, words):
    refused(write(tmp_path, raw), field, *words)


def test_utf8_with_bom_and_non_ascii_text_load(tmp_path):
    text = T1_TEXT.replace('summary: "Head-on', 'summary: "Begegnung \u00e4\u00f6 Head-on', 1)
    sc = make_scenario(write(tmp_path, "\ufeff" + text))
    assert sc.spec.summary.startswith("Begegnung \u00e4\u00f6")


def test_cli_prints_one_escaped_line_with_exit_code_3(tmp_path):
    """``[x, y]`` in the message and a path holding ``[/]`` survive rich, on one line, code 3."""
    folder = tmp_path / "a[" / "]b"
    folder.mkdir(parents=True)
    p = write(folder, edited(map__bounds=[10.0, 0.0, 5.0, 100.0]), "bad[s].yaml")
    code = "import sys; from trace_forecast.cli.main import main; sys.argv[0] = 'tf'; main()"
    res = subprocess.run(
        [sys.executable, "-c", code, "show", str(p), "--json"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert res.returncode == 3, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and res.stdout == "", res.stderr
    assert lines[0].startswith(f"error: {p}: field 'map.bounds'"), lines[0]
    assert "[xmin, ymin, xmax, ymax]" in lines[0]


def test_print_error_prints_text_literally(capsys):
    from trace_forecast.cli.main import print_error

    msg = "a[/]b/x.yaml: field 'c[0]': write [x, y] in [s] [bold]not bold[/bold] \\"
    print_error(
        ScenarioError("a[/]b/x.yaml", "c[0]", "write [x, y] in [s] [bold]not bold[/bold] \\")
    )
    assert capsys.readouterr().err == f"error: {msg}\n"
