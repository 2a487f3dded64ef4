"""Every script under benchmarks/ answers --help (and does nothing else), and none writes
into the tracked docs/ unless asked by a flag."""

import runpy
import sys
from pathlib import Path

import pytest

BENCHMARKS = sorted((Path(__file__).resolve().parent.parent / "benchmarks").glob("*.py"))


@pytest.mark.parametrize("script", BENCHMARKS, ids=lambda p: p.name)
def test_benchmark_answers_help(script, monkeypatch, capsys):
    monkeypatch.setattr(sys, "argv", [str(script), "--help"])
    with pytest.raises(SystemExit) as stop:
        runpy.run_path(str(script), run_name="__main__")
    assert stop.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith("usage:") and script.name in out
    assert out.count("\n") > 3  # the docstring too: what the script measures


def test_only_one_script_names_docs_and_only_behind_a_flag(monkeypatch, capsys):
    # bench_detect reads the bundled set's tracked no-camera result as its reference camera
    readers = {"bench_detect.py"}
    for name in readers:
        text = (BENCHMARKS[0].parent / name).read_text()
        assert not any(w in text for w in ("write", "rmtree", "unlink", "shutil")), name
    naming = [p.name for p in BENCHMARKS if "docs/" in p.read_text() and p.name not in readers]
    assert naming == ["takahashi_from_images.py"]
    monkeypatch.setattr(sys, "argv", ["takahashi_from_images.py", "--help"])
    with pytest.raises(SystemExit):
        runpy.run_path(str(BENCHMARKS[0].parent / naming[0]), run_name="__main__")
    out = capsys.readouterr().out
    assert "default out/takahashi2012" in out and "--update-docs" in out
