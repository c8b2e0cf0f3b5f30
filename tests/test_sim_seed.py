"""A seed that cannot seed numpy is one clear error wherever an episode is made (issue 11, item 7)."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from trace_forecast import make_episode, make_scenario
from trace_forecast.errors import InputError


@pytest.mark.parametrize("seed", [-1, True, 1.5, "3"])
def test_make_episode_refuses_a_bad_seed(seed):
    with pytest.raises(InputError, match="seed must be a whole number ≥ 0"):
        make_episode(make_scenario("T3"), seed)


def test_numpy_integer_seeds_are_the_same_episode():
    sc = make_scenario("T3")
    a, b = make_episode(sc, 4), make_episode(sc, np.int64(4))
    np.testing.assert_array_equal(a.target, b.target)


@pytest.mark.parametrize(
    "args",
    [
        ["show", "T3", "--seed", "-1", "--json"],
        ["groundtruth", "T3", "--update", "0", "--seed", "-1", "--json"],
        ["propose", "T3", "--seed", "-1"],
    ],
    ids=["show", "groundtruth", "propose"],
)
def test_cli_bad_seed_is_one_line_exit_3(args, tmp_path):
    code = "import sys; from trace_forecast.cli.main import main; sys.argv = ['trace-forecast', *sys.argv[1:]]; main()"
    r = subprocess.run(
        [sys.executable, "-c", code, *args],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        timeout=120,
    )
    assert r.returncode == 3, r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "seed must be a whole number" in lines[0], r.stderr
    assert "Traceback" not in r.stderr
