"""Clicking the first frame's fiducials (`pick`)."""

import json

import cv2
import numpy as np
import pytest

from mirror_factors.apps.cli import main


def test_pick_clicks_become_first_frame_and_headless_is_one_line(tmp_path, monkeypatch,
                                                               capsys):
    from mirror_factors.frontend import picking

    img = np.zeros((120, 160), np.uint8)
    clicks = [(10.0, 20.0), (50.5, 60.0), (100.0, 30.0)]
    titles = []
    got = picking.click_points(img, ["F1", "F2", "F3"], lambda n: clicks[:n], titles.append)
    assert got == {"F1": [10.0, 20.0], "F2": [50.5, 60.0], "F3": [100.0, 30.0]}
    assert "F1, F2, F3" in titles[0]
    with pytest.raises(picking.InputError, match="at least 3"):
        picking.click_points(img, ["F1", "F2", "F3"], lambda n: clicks[:2], titles.append)
    with pytest.raises(picking.InputError, match="outside the image"):
        picking.click_points(img, ["F1", "F2", "F3"], lambda n: [(500.0, 1.0)] * 3,
                             titles.append)
    # through the command, with matplotlib's ginput standing in for the user
    cv2.imwrite(str(tmp_path / "f0.png"), img)
    (tmp_path / "fid.json").write_text(json.dumps(
        {"points": {"F1": [0, 0, 0], "F2": [0.1, 0, 0], "F3": [0, 0.1, 0]}}))
    import matplotlib.pyplot as plt

    monkeypatch.setattr(picking, "_HEADLESS", set())
    monkeypatch.setattr(plt, "ginput", lambda n, timeout=0: clicks[:n])
    out = tmp_path / "clicked.json"
    assert main(["pick", str(tmp_path / "f0.png"), "--fiducials", str(tmp_path / "fid.json"),
                 "-o", str(out)]) == 0
    data = json.loads(out.read_text())
    assert data["first_frame"]["F2"] == [50.5, 60.0] and data["points"]["F3"] == [0, 0.1, 0]
    assert main(["pick", str(tmp_path / "f0.png"), "--fiducials", str(tmp_path / "fid.json"),
                 "-o", str(out)]) == 2  # exists: not overwritten without --force
    monkeypatch.setattr(picking, "_HEADLESS", {"agg"})
    assert main(["pick", str(tmp_path / "f0.png"), "--fiducials", str(tmp_path / "fid.json"),
                 "-o", str(tmp_path / "other.json"), "--force"]) == 2
    assert "needs a display" in capsys.readouterr().err
    assert not (tmp_path / "other.json").exists()
