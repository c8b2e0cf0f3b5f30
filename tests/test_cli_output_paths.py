"""Output paths the file system refuses are one ``error:`` line with exit 3, before any work.

Before, ``run --out FILE`` ran the whole episode and then ended in a FileExistsError traceback
(exit 1); ``render -o DIR``, ``groundtruth -o FILE/x.json``, ``traffic --plot``, ``critic train
--out``, ``--transcript`` and the rest did the same. ``errors.check_writable`` checks each path
where the command starts; ``cli.main`` turns any other refused path into the same one line.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

from trace_forecast.cli import main as cli_main
from trace_forecast.errors import InputError, check_writable

DATA = Path(__file__).parent / "data" / "commonroad"


def _main(monkeypatch, capsys, *args: str) -> tuple[int, str, str]:
    monkeypatch.setattr(sys, "argv", ["trace-forecast", *args])
    with pytest.raises(SystemExit) as e:
        cli_main.main()
    out, err = capsys.readouterr()
    return e.value.code, out, err


@pytest.fixture
def in_the_way(tmp_path, monkeypatch):
    """A plain file named ``afile`` in a fresh working folder."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "afile").write_text("keep me")
    return tmp_path


@pytest.mark.parametrize(
    "args, option",
    [
        (("run", "T3", "--method", "cv", "--out", "afile"), "--out"),
        (("run", "T3", "--method", "cv", "--out", "r", "--transcript", "afile/t.jsonl"), "--transcript"),
        (("run", "T3", "--method", "cv", "--out", "r", "--vlm-cache", "afile"), "--vlm-cache"),
        (("run", str(DATA / "USA_Peach-4_8_T-1.xml"), "--method", "cv", "--out", "r",
          "--export-commonroad", "afile/x.xml"), "--export-commonroad"),
        (("bench", "--tasks", "T3", "--methods", "cv", "--runs", "1", "--out", "afile"), "--out"),
        (("render", "T3", "-o", "."), "--output"),
        (("groundtruth", "T3", "-o", "afile/g.json"), "--out"),
        (("traffic", str(DATA / "USA_Peach-4_8_T-1.xml"), "--plot", "afile/p.png"), "--plot"),
        (("propose", "T3", "--out", "afile/p.json"), "--out"),
        (("critic", "train", "--steps", "1", "--out", "afile"), "--out"),
    ],
    ids=["run-out", "transcript", "vlm-cache", "export", "bench-out", "render-dir", "gt-below-file",
         "traffic-plot", "propose", "critic-out"],
)  # fmt: skip
def test_a_refused_output_path_is_one_line_exit_3_before_any_work(
    in_the_way, monkeypatch, capsys, args, option
):
    before = sorted(p.name for p in in_the_way.iterdir())
    code, out, err = _main(monkeypatch, capsys, *args)
    assert code == 3, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"error: {option} "), err
    assert "Traceback" not in err and out == ""
    # Nothing ran and nothing was written: no output folder, the file in the way untouched.
    assert sorted(p.name for p in in_the_way.iterdir()) == before
    assert (in_the_way / "afile").read_text() == "keep me"


def test_check_writable_names_what_is_in_the_way_and_creates_nothing(tmp_path):
    f = tmp_path / "f"
    f.write_text("x")
    cases = [
        (f, "folder", "is a file, and a folder is needed here"),
        (tmp_path, "file", "is a folder"),
        (f / "x.png", "file", f"{f} is a file, so nothing can be written below it"),
        (f / "a" / "b", "folder", f"{f} is a file"),
    ]
    for path, kind, says in cases:
        with pytest.raises(InputError, match="--opt .*" + says.split(",")[0]):
            check_writable(path, "--opt", kind)
    for path, kind in [(tmp_path / "new" / "deep" / "x.png", "file"), (tmp_path / "n", "folder"),
                       (tmp_path, "folder"), (f, "file"), (None, "file")]:  # fmt: skip
        check_writable(path, "--opt", kind)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f"]  # checked, nothing created


def test_any_other_refused_path_is_one_line_exit_3(monkeypatch, capsys):
    def refused():
        raise IsADirectoryError(21, "Is a directory", "out/figures")

    monkeypatch.setattr(cli_main, "app", refused)
    code, _, err = _main(monkeypatch, capsys)
    assert code == 3
    assert err.strip() == "error: out/figures: Is a directory; check the path, or pass another one"


def test_an_os_error_without_a_path_is_still_a_bug(monkeypatch):
    def broken():
        raise OSError("something internal")

    monkeypatch.setattr(cli_main, "app", broken)
    monkeypatch.setattr(sys, "argv", ["trace-forecast"])
    with pytest.raises(OSError, match="something internal"):
        cli_main.main()
