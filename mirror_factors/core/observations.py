"""The observations of a mirror calibration, in memory: intrinsics, base-frame points, and the
pixels of every image.

:meth:`ObservationSet.from_arrays` builds and validates a set from arrays (a simulator, a
detector, a program of the user's); :meth:`ObservationSet.to_dict` gives its file form
(:mod:`mirror_factors.calibration.observations` reads and writes the file). Points are
base-frame coordinates in any unit (``None``: unknown in the base frame, to reconstruct);
pixels are raw (distorted) image coordinates.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from mirror_factors.core.cameras import Camera
from mirror_factors.errors import InputError

UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001, "in": 0.0254}  # metres per unit
MAX_COORDINATE = 1e9  # |x| of a base point: beyond it float precision of the model breaks
INTRINSIC_GROUPS = ("focal", "principal", "distortion")
PIXEL_SIGMA_RANGE = (1e-6, 1e4)  # px: a stated pixel sigma outside it is not a noise level


@dataclass(slots=True)
class ImageObservations:
    """The pixels of one image: ``point_ids`` (k,) and raw ``pixels`` (k, 2)."""

    name: str
    point_ids: list[str]
    pixels: NDArray[np.float64]
    path: str | None = None  # the image file, relative to the observation file's folder


@dataclass
class ObservationSet:
    """A whole observation set: ``refine_intrinsics`` names the camera parameter groups to
    estimate by default (``detect`` sets it when it estimated the camera itself)."""

    camera: Camera
    points_in_base: dict[str, NDArray[np.float64] | None]
    pixel_sigma: float | None  # per-axis pixel noise; None: "auto", estimated from residuals
    images: list[ImageObservations]
    refine_intrinsics: tuple[str, ...] = ()
    units: str | None = None  # the unit of the points: m, cm, mm or in (None: not stated)
    # relabellings (id -> id) under which the target looks the same: each image's labels are
    # known up to one of them, chosen by the initializer (see parse_symmetries)
    symmetries: tuple[dict[str, str], ...] = ()

    @property
    def known_ids(self) -> list[str]:
        return [k for k, v in self.points_in_base.items() if v is not None]

    @property
    def unknown_ids(self) -> list[str]:
        return [k for k, v in self.points_in_base.items() if v is None]

    @classmethod
    def from_arrays(cls, camera: Camera, points_in_base: Mapping[str, ArrayLike | None],
                    images: Iterable[tuple[str, Sequence[str], ArrayLike]
                                     | ImageObservations],
                    pixel_sigma: float | None = 1.0, refine_intrinsics: Sequence[str] = (),
                    units: str | None = None,
                    symmetries: Sequence[Mapping[str, str]] = ()) -> ObservationSet:
        """A validated set from arrays; an :class:`InputError` names what is wrong and where.

        ``points_in_base``: id -> base-frame (3,) or None (unknown, to reconstruct);
        ``images``: (name, point ids (k,), raw pixels (k, 2)) triples or
        :class:`ImageObservations`; ``pixel_sigma``: per-axis px, None for "auto";
        ``symmetries``: relabellings under which the target looks the same
        (:func:`parse_symmetries`).
        """
        if not isinstance(camera, Camera):
            raise InputError(f"camera: expected a Camera, got {type(camera).__name__}")
        points = {str(pid): checked_point(p, f"points.{pid}") for pid, p in points_in_base.items()}
        if not points:
            raise InputError("points: expected at least one point")
        if pixel_sigma is not None:
            lo, hi = PIXEL_SIGMA_RANGE
            if not (isinstance(pixel_sigma, (int, float)) and lo <= pixel_sigma <= hi):
                raise InputError(f"pixel_sigma must be None (\"auto\") or pixels in "
                                 f"[{lo:g}, {hi:g}], got {pixel_sigma!r}")
            pixel_sigma = float(pixel_sigma)
        parsed = [_image(img, points) for img in images]
        if not parsed:
            raise InputError("images: the list is empty")
        names = [img.name for img in parsed]
        if len(set(names)) != len(names):
            twice = next(n for k, n in enumerate(names) if n in names[:k])
            raise InputError(f"image '{twice}': duplicate image name")
        bad = [g for g in refine_intrinsics if g not in INTRINSIC_GROUPS]
        if bad:
            raise InputError(f"refine_intrinsics: unknown group '{bad[0]}' (expected "
                             f"{', '.join(INTRINSIC_GROUPS)})")
        if units is not None and units not in UNITS:
            raise InputError(f"units must be one of {', '.join(UNITS)}, got {units!r}")
        return cls(camera, points, pixel_sigma, parsed, tuple(refine_intrinsics), units,
                   parse_symmetries([dict(s) for s in symmetries], points, "symmetries"))

    def to_dict(self) -> dict[str, Any]:
        """The observation file's content (JSON types)."""
        out: dict[str, Any] = {"camera": self.camera.to_dict()}
        if self.refine_intrinsics:
            out["refine_intrinsics"] = list(self.refine_intrinsics)
        if self.units is not None:
            out["units"] = self.units
        out["points"] = {pid: None if p is None else np.asarray(p, dtype=float).tolist()
                         for pid, p in self.points_in_base.items()}
        out["pixel_sigma"] = "auto" if self.pixel_sigma is None else self.pixel_sigma
        if self.symmetries:
            out["symmetries"] = [dict(s) for s in self.symmetries]
        out["images"] = [{"name": img.name, **({} if img.path is None else {"path": img.path}),
                          "observations": dict(zip(img.point_ids, img.pixels.tolist(),
                                                   strict=True))}
                         for img in self.images]
        return out


def checked_point(p: ArrayLike | None, where: str) -> NDArray[np.float64] | None:
    """A base-frame point (3,) checked: finite and within :data:`MAX_COORDINATE` (None stays
    None: a point unknown in the base frame); an :class:`InputError` naming ``where``."""
    if p is None:
        return None
    a = np.asarray(p, dtype=float)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise InputError(f"{where}: expected 3 finite coordinates, got shape {a.shape}")
    if np.abs(a).max() > MAX_COORDINATE:
        raise InputError(f"{where}: coordinates beyond {MAX_COORDINATE:g} in magnitude are "
                         "not a point in any unit")
    return a


def _image(img: tuple[str, Sequence[str], ArrayLike] | ImageObservations,
           points: Mapping[str, Any]) -> ImageObservations:
    """One image checked: a string name, distinct known ids, finite (k, 2) pixels."""
    if isinstance(img, ImageObservations):
        name, ids, pixels, path = img.name, img.point_ids, img.pixels, img.path
    else:
        name, ids, pixels = img
        path = None
    if not isinstance(name, str):
        raise InputError(f"image {name!r}: the name must be a string")
    ids = [str(pid) for pid in ids]
    px = np.asarray(pixels, dtype=float)
    if px.ndim != 2 or px.shape[1] != 2 or len(px) != len(ids):
        raise InputError(f"image '{name}': expected pixels of shape ({len(ids)}, 2) for its "
                         f"{len(ids)} point ids, got {px.shape}")
    if not np.isfinite(px).all():  # the method: np.all's dispatch costs 4 us an image
        raise InputError(f"image '{name}': pixels must be finite")
    unknown = [pid for pid in ids if pid not in points]
    if unknown:
        raise InputError(f"image '{name}': observes unknown point id '{unknown[0]}'")
    if len(set(ids)) != len(ids):
        raise InputError(f"image '{name}': a point id appears twice")
    return ImageObservations(name, ids, px, path)


MAX_SYMMETRIES = 7  # a target with more (a group of order above 8) is not supported


def parse_symmetries(data: Any, points: dict[str, NDArray[np.float64] | None], where: str
                     ) -> tuple[dict[str, str], ...]:
    """``symmetries``: relabellings of the known points under which the target looks the same,
    e.g. ``[{"P1": "P35", "P35": "P1", ...}]`` for a board whose colours do not break its 180
    deg symmetry. Each maps a point id to the id the point takes after the turn (ids left out
    stay); with the identity they must form a group (every composition listed). Each image's
    labels are then known only up to one of them: the initializer chooses per image, by the
    geometry, and checks that each is a rigid motion of the points."""
    if not isinstance(data, list) or len(data) > MAX_SYMMETRIES:
        raise InputError(f"{where}: expected a list of at most {MAX_SYMMETRIES} objects of "
                         "point id -> point id")
    out: list[dict[str, str]] = []
    for k, sym in enumerate(data):
        if not (isinstance(sym, dict) and all(isinstance(v, str) for v in sym.values())):
            raise InputError(f"{where}[{k}]: expected an object of point id -> point id")
        bad = next((p for p in [*sym, *sym.values()] if points.get(p) is None), None)
        if bad is not None:
            raise InputError(f"{where}[{k}]: '{bad}' is not a point known in the base frame")
        moved = {a: b for a, b in sym.items() if a != b}
        if set(moved.values()) != set(moved) or not moved:
            raise InputError(f"{where}[{k}]: " + ("the identity" if not moved else
                             "not a permutation (the ids it maps to differ from those it maps)"))
        if moved in out:
            raise InputError(f"{where}[{k}]: listed twice")
        out.append(moved)
    for a in out:  # closed under composition (the inverses then follow)
        for b in out:
            ab = {p: a.get(b.get(p, p), b.get(p, p)) for p in {*a, *b}}
            ab = {p: q for p, q in ab.items() if p != q}
            if ab and ab not in out:
                raise InputError(f"{where}: the composition of symmetries[{out.index(a)}] and "
                                 f"[{out.index(b)}] is not listed (with the identity they must "
                                 "form a group)")
    return tuple(out)
