"""Inputs to grey frames: image files, folders, globs, every frame of videos (and, through
:mod:`mirror_factors.frontend.bags`, the images of a ROS bag), as one :class:`FrameSource`
for every detector."""

from __future__ import annotations

import glob
import os
import tempfile
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from mirror_factors.core.cameras import Camera
from mirror_factors.errors import InputError

Frame = tuple[str, str, NDArray[np.uint8]]  # (name, path, grey image)
IMAGE_SUFFIXES = {".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".pgm", ".ppm"}
VIDEO_SUFFIXES = {".avi", ".mp4", ".mov", ".mkv", ".webm", ".mpg", ".mpeg", ".m4v"}
MIN_FRAME_SIDE = 32  # px: smaller shows no target (and breaks OpenCV's adaptive threshold)


def expand_inputs(specs: Iterable[str]) -> list[Path]:
    """Files from folders (their images, sorted), globs and plain paths, in order given."""
    out: list[Path] = []
    for spec in specs:
        p = Path(spec)
        if p.is_dir():
            files = sorted(f for f in p.iterdir() if f.suffix.lower() in IMAGE_SUFFIXES)
            if not files:
                raise InputError(f"{p}: no images in this folder")
            out += files
        elif any(ch in spec for ch in "*?["):
            files = sorted(Path(f) for f in glob.glob(spec))
            if not files:
                raise InputError(f"{spec}: the pattern matches no file")
            out += files
        elif p.is_file():
            out.append(p)
        elif p.exists():
            raise InputError(f"{p}: not an image, video or folder")
        else:
            raise InputError(f"{p}: no such file or folder")
    return out


@contextmanager
def _decoder_messages(where: str, notes: list[str] | None) -> Iterator[None]:
    """Keep what C decoders (libjpeg, FFmpeg) write to the process's stderr off the terminal;
    with ``notes``, each message becomes a one-line note naming ``where``."""
    try:
        saved = os.dup(2)
    except OSError:  # no stderr to guard
        yield
        return
    with tempfile.TemporaryFile() as sink:
        os.dup2(sink.fileno(), 2)
        try:
            yield
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            sink.seek(0)
            text = sink.read().decode(errors="replace").strip()
            if text and notes is not None:
                notes.append(f"{where}: the decoder reports: "
                             + " / ".join(ln.strip() for ln in text.splitlines()[:3]))


def _big_enough(gray: NDArray[np.uint8], where: str, notes: list[str] | None) -> bool:
    if min(gray.shape[:2]) >= MIN_FRAME_SIDE:
        return True
    if notes is not None:
        notes.append(f"{where}: {gray.shape[1]}x{gray.shape[0]} px is too small to show a "
                     f"target (under {MIN_FRAME_SIDE} px a side): skipped")
    return False


# a frame as an input gives it: (name, path, where, image in the file's own colours and
# depth, or None where it cannot be read); ``where`` names it in notes and errors
Raw = tuple[str, str, str, "NDArray | None"]


@dataclass
class FrameSource:
    """The frames of one input (files and videos, a ROS bag topic), with what the input
    says of them; iterating gives ``(name, path, grey image)``.

    ``read`` makes the input's frames afresh (already thinned by ``--every`` and the like),
    an unreadable one as ``None`` (its note already written; see :data:`Raw`). Iterating
    applies the checks every input shares: frames too small to show a target are skipped
    with a note, as are unreadable ones (counted), and every frame must have the first
    one's size (a second resolution is an :class:`InputError` naming both: one set of
    intrinsics fits one resolution).

    ``expected``: the frame count the container states (for progress; 0 when unknown);
    ``count``: frames met by the last iteration (skipped ones included); ``camera``:
    intrinsics the input carries (a bag's ``camera_info``), ``camera_from`` says where
    from."""

    read: Callable[[], Iterator[Raw]]
    notes: list[str] | None = None
    expected: int = 0
    camera: Camera | None = None
    camera_from: str = ""
    count: int = field(default=0, init=False)

    def __iter__(self) -> Iterator[Frame]:
        self.count = 0
        unreadable = 0
        first: tuple[tuple[int, int], str] | None = None
        for name, path, where, img in self.read():
            self.count += 1
            if img is None:
                unreadable += 1
                continue
            gray = to_gray(img)
            if not _big_enough(gray, where, self.notes):
                continue
            size = (gray.shape[1], gray.shape[0])
            if first is None:
                first = size, where
            elif size != first[0]:
                (w0, h0), where0 = first
                raise InputError(f"{where}: the image is {size[0]}x{size[1]} px but {where0} "
                                 f"(the first frame) is {w0}x{h0} px: one camera, one "
                                 "resolution (detect each size on its own)")
            yield name, path, gray
        if unreadable > 1 and self.notes is not None:
            self.notes.append(f"{unreadable} of {self.count} frames could not be read "
                              "(skipped)")


def frames(paths: list[Path], notes: list[str] | None = None, every: int = 1) -> FrameSource:
    """The frames of image files and of every frame of video files (every ``every``-th of
    them), as a :class:`FrameSource`: what the decoders complain of (a truncated JPEG, a
    damaged video) goes to ``notes``, as do frames too small to show a target and image
    files OpenCV cannot read (an empty or corrupt file: skipped, not the end of the run)."""
    return FrameSource(lambda: _file_frames(paths, notes, every), notes)


def open_source(inputs: list[str], notes: list[str], *, bag: str | None = None,
                topic: str | None = None, camera_info_topic: str | None = None,
                every: int = 1, max_rate: float | None = None,
                want_camera: bool = True) -> FrameSource:
    """The frames ``detect`` reads: the image files, folders, globs and videos ``inputs``,
    or one ``topic`` of the ROS ``bag`` (see :func:`mirror_factors.frontend.bags.open_bag`;
    with ``want_camera``, its ``camera_info`` gives the intrinsics). ``every``: every N-th
    frame only; ``max_rate`` (Hz, bags only): frames at least 1 / max_rate s apart."""
    if isinstance(every, bool) or not isinstance(every, int) or every < 1:
        raise InputError(f"--every takes a whole number of frames >= 1, got {every}")
    if max_rate is not None and not (max_rate > 0 and np.isfinite(max_rate)):
        raise InputError(f"--max-rate takes a positive rate in Hz, got {max_rate}")
    if bag is not None:
        if inputs:
            raise InputError(f"give images or --bag, not both ({inputs[0]} and --bag {bag})")
        from mirror_factors.frontend.bags import open_bag

        return open_bag(bag, topic, notes, camera_info_topic=camera_info_topic, every=every,
                        max_rate=max_rate, want_camera=want_camera)
    for flag, value in (("--topic", topic), ("--camera-info-topic", camera_info_topic)):
        if value is not None:
            raise InputError(f"{flag} names a topic of a ROS bag: it needs --bag")
    if max_rate is not None:
        raise InputError("--max-rate thins by the messages' times: it needs --bag (use "
                         "--every for files and videos)")
    if not inputs:
        raise InputError("nothing to read: give images, folders, globs or videos, or --bag "
                         "PATH --topic TOPIC")
    paths = expand_inputs(inputs)
    source = frames(paths, notes, every)
    source.expected = -(-count_frames(paths) // every)
    return source


def _file_frames(paths: list[Path], notes: list[str] | None, every: int) -> Iterator[Raw]:
    k_all = -1
    for path in paths:
        if path.suffix.lower() in VIDEO_SUFFIXES:
            with _decoder_messages(str(path), notes):
                cap = cv2.VideoCapture(str(path))
            if not cap.isOpened():
                raise InputError(f"{path}: cannot open the video")
            k = 0
            try:
                while True:
                    k_all += 1
                    keep = k_all % every == 0
                    with _decoder_messages(f"{path}: frame {k}", notes):
                        ok, frame = cap.read() if keep else (cap.grab(), None)
                    if not ok:
                        break
                    if keep:
                        yield f"{path.stem}_{k:06d}", str(path), f"{path}: frame {k}", frame
                    k += 1
            finally:
                cap.release()
            if k == 0:
                raise InputError(f"{path}: the video has no readable frame")
        else:
            k_all += 1
            if k_all % every:
                continue
            with _decoder_messages(str(path), notes):
                img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
            if img is None and notes is not None:
                size = path.stat().st_size if path.is_file() else 0
                notes.append(f"{path}: " + ("an empty file" if size == 0 else
                                            "not an image OpenCV can read") + ": skipped")
            yield path.stem, str(path), str(path), img


def count_frames(paths: list[Path]) -> int:
    """Frames in ``paths`` (a video's frame count as its container states it)."""
    n = 0
    for path in paths:
        if path.suffix.lower() in VIDEO_SUFFIXES:
            cap = cv2.VideoCapture(str(path))
            n += max(int(cap.get(cv2.CAP_PROP_FRAME_COUNT)), 0)
            cap.release()
        else:
            n += 1
    return n


def to_gray(img: NDArray) -> NDArray[np.uint8]:
    """A grey 8-bit image of a decoded frame (BGR, BGRA, grey; 16-bit scaled to its range)."""
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2GRAY if img.shape[2] == 4 else cv2.COLOR_BGR2GRAY)
    if img.dtype != np.uint8:
        img = cv2.normalize(img, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    return img


def relpath(path: str, start: Path) -> str:
    """``path`` relative to ``start`` where it can be (for the observation file)."""
    try:
        return os.path.relpath(path, start)
    except ValueError:  # another drive on Windows
        return path
