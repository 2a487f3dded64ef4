"""Output checks: a folder for several outputs may be missing (it is made), never a file."""

import pytest

from mirror_factors.errors import InputError, OutputExistsError
from mirror_factors.io.output import check_output_folder


def test_an_output_folder_may_be_missing_but_not_a_file_nor_full(tmp_path):
    missing = tmp_path / "study" / "run1"
    assert check_output_folder(missing, ["study.json"], force=False) == missing
    assert not missing.exists()  # made when written, not by the check
    (tmp_path / "file").write_text("x")
    with pytest.raises(InputError, match="not a directory"):
        check_output_folder(tmp_path / "file", ["study.json"], force=False)
    with pytest.raises(InputError, match="cannot be created"):
        check_output_folder(tmp_path / "file" / "sub", ["study.json"], force=False)
    (tmp_path / "study.json").write_text("{}")
    with pytest.raises(OutputExistsError, match="study.json exists"):
        check_output_folder(tmp_path, ["study.json"], force=False)
    assert check_output_folder(tmp_path, ["study.json"], force=True) == tmp_path


def test_study_writes_into_a_folder_it_makes(tmp_path, monkeypatch):
    """``study -o study/`` on a missing folder (it was 'no such directory' where ``report
    -o`` makes its folder); the sweeps themselves replaced by a stub here."""
    import mirror_factors.apps.study as study
    from mirror_factors.apps.cli import main

    def write(result, folder):
        folder.mkdir(parents=True, exist_ok=True)
        (folder / "study.md").write_text("tables\n")
        return [folder / "study.md"]

    monkeypatch.setattr(study, "run_study", lambda *a, **k: {})
    monkeypatch.setattr(study, "write_study", write)
    assert main(["study", "-o", str(tmp_path / "new") + "/", "--trials", "1"]) == 0
    assert (tmp_path / "new" / "study.md").exists()
