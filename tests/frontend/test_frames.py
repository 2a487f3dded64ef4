"""The frame stream every detector reads: unreadable images skipped and counted, one
resolution per run, every N-th frame."""

import cv2
import numpy as np
import pytest

from mirror_factors.apps.cli import main
from mirror_factors.errors import InputError
from mirror_factors.frontend.frames import expand_inputs, frames, open_source


def _write_images(folder, sizes):
    rng = np.random.default_rng(0)
    for k, (w, h) in enumerate(sizes):
        cv2.imwrite(str(folder / f"f{k}.png"), rng.integers(0, 255, (h, w), dtype=np.uint8))


def test_empty_and_corrupt_images_are_skipped_with_a_note_and_counted(tmp_path):
    _write_images(tmp_path, [(64, 48)] * 3)
    (tmp_path / "f1.png").write_bytes(b"")  # a 0-byte file (a copy that failed)
    (tmp_path / "f3.jpg").write_bytes(b"\xff\xd8\xff\xe0 not a jpeg at all")
    notes = []
    source = frames(expand_inputs([str(tmp_path)]), notes)
    got = [name for name, _, _ in source]
    assert got == ["f0", "f2"] and source.count == 4
    assert any("f1.png: an empty file: skipped" in n for n in notes)
    assert any("f3.jpg: not an image OpenCV can read: skipped" in n for n in notes)
    assert "2 of 4 frames could not be read (skipped)" in notes


def test_a_second_resolution_is_refused_naming_both(tmp_path, capsys):
    _write_images(tmp_path, [(64, 48), (64, 48), (80, 60)])
    with pytest.raises(InputError, match=r"f2.png: the image is 80x60 px but .*f0.png "
                                         r"\(the first frame\) is 64x48 px"):
        list(frames(expand_inputs([str(tmp_path)])))
    out = tmp_path / "obs.json"
    assert main(["detect", str(tmp_path), "--chessboard", "7x6", "--square", "25", "-o",
                 str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "80x60" in err and "64x48" in err and not out.exists()


def test_every_nth_frame_of_files_and_the_arguments_checked(tmp_path):
    _write_images(tmp_path, [(64, 48)] * 5)
    source = open_source([str(tmp_path)], [], every=2)
    assert [name for name, _, _ in source] == ["f0", "f2", "f4"] and source.expected == 3
    for kwargs, message in (({"every": 0}, "--every takes a whole number"),
                            ({"max_rate": -1.0}, "--max-rate takes a positive rate"),
                            ({"max_rate": 4.0}, "it needs --bag"),
                            ({"topic": "/cam/image_raw"}, "--topic names a topic")):
        with pytest.raises(InputError, match=message):
            open_source([str(tmp_path)], [], **kwargs)
    with pytest.raises(InputError, match="nothing to read"):
        open_source([], [])


def test_every_nth_frame_of_a_video_keeps_its_frame_numbers(tmp_path):
    video = tmp_path / "run.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10, (64, 48), False)
    assert writer.isOpened()
    for k in range(7):
        writer.write(np.full((48, 64), 30 * k, np.uint8))
    writer.release()
    source = open_source([str(video)], [], every=3)
    got = [(name, int(np.median(gray))) for name, _, gray in source]
    assert [name for name, _ in got] == ["run_000000", "run_000003", "run_000006"]
    assert all(abs(level - 30 * int(name[-1])) <= 3 for name, level in got)  # those frames
    assert source.expected == 3 and source.count == 3
