"""The simulation study: reproducible bit for bit, whatever the number of processes."""

import json

import pytest

from mirror_factors.apps.cli import main
from mirror_factors.apps.study import SWEEPS, markdown_tables, run_study, run_trial


def test_trial_is_deterministic_and_sane():
    a = run_trial({"n_images": 20}, seed=5)
    b = run_trial({"n_images": 20}, seed=5)
    assert a == b
    assert a["global_minimum"] and a["iterations"] > 0 and a["nees"] > 0
    assert len(a["crb_diag"]) == 6 and min(a["crb_diag"]) > 0


def test_study_same_with_one_or_two_workers(monkeypatch):
    monkeypatch.setitem(SWEEPS, "rotation", SWEEPS["rotation"].__class__(
        "rotation_deg", "rotation", (20.0, 30.0)))
    one = run_study(trials=2, sweeps=["rotation"], workers=1)
    two = run_study(trials=2, sweeps=["rotation"], workers=2)
    assert json.dumps(one, sort_keys=True) == json.dumps(two, sort_keys=True)
    table = markdown_tables(one)
    assert "| 20 |" in table and "| 30 |" in table


def test_study_cli_errors(tmp_path, capsys):
    assert main(["study", "-o", str(tmp_path), "--sweeps", "bogus"]) == 2
    assert "--sweeps" in capsys.readouterr().err
    (tmp_path / "study.json").write_text("{}")
    assert main(["study", "-o", str(tmp_path), "--sweeps", "noise"]) == 2


@pytest.mark.parametrize("name", list(SWEEPS))
def test_sweeps_cover_the_paper(name):
    sw = SWEEPS[name]
    assert len(sw.values) >= 5
