"""Input files to grey frames: image files, folders, globs and every frame of videos."""

from __future__ import annotations

import glob
import os
import tempfile
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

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


def frames(paths: list[Path], notes: list[str] | None = None) -> Iterator[Frame]:
    """``(name, path, gray image)`` for image files and every frame of video files; what the
    decoders complain of (a truncated JPEG, a damaged video) goes to ``notes``, as do frames
    too small to show a target (skipped)."""
    for path in paths:
        if path.suffix.lower() in VIDEO_SUFFIXES:
            with _decoder_messages(str(path), notes):
                cap = cv2.VideoCapture(str(path))
            if not cap.isOpened():
                raise InputError(f"{path}: cannot open the video")
            k = 0
            try:
                while True:
                    with _decoder_messages(f"{path}: frame {k}", notes):
                        ok, frame = cap.read()
                    if not ok:
                        break
                    gray = _gray(frame)
                    if _big_enough(gray, f"{path}: frame {k}", notes):
                        yield f"{path.stem}_{k:06d}", str(path), gray
                    k += 1
            finally:
                cap.release()
            if k == 0:
                raise InputError(f"{path}: the video has no readable frame")
        else:
            with _decoder_messages(str(path), notes):
                img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
            if img is None:
                raise InputError(f"{path}: not an image OpenCV can read")
            gray = _gray(img)
            if _big_enough(gray, str(path), notes):
                yield path.stem, str(path), gray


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


def _gray(img: NDArray) -> NDArray[np.uint8]:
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
