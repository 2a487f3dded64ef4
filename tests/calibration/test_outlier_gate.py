"""The outlier gate fitted to the residuals: heavy-tailed inliers are kept, gross errors go."""

import math

import numpy as np

from mirror_factors.calibration.pipeline import calibrate
from mirror_factors.calibration.results import result_dict
from mirror_factors.calibration.statistics import CHI2_2DOF_999, mixture_gate
from mirror_factors.core.observations import ObservationSet
from mirror_factors.core.simulation import simulate

AREA = 640.0 * 480.0


def _student_norms(rng: np.random.Generator, n: int, dof: float, scale: float) -> np.ndarray:
    """Norms of n isotropic 2-d Student t vectors (scale px)."""
    w = rng.chisquare(dof, size=(n, 1)) / dof
    return np.linalg.norm(rng.normal(scale=scale, size=(n, 2)) / np.sqrt(w), axis=1)


def test_gaussian_inliers_with_uniform_gross_errors_keep_the_chi2_gate():
    rng = np.random.default_rng(3)
    inl = np.linalg.norm(rng.normal(scale=0.5, size=(1900, 2)), axis=1)
    gross = np.linalg.norm(rng.uniform(-300, 300, size=(100, 2)), axis=1)
    g = mixture_gate(np.concatenate([inl, gross]), 0, 0.5, AREA)
    assert g.dof >= 30 and abs(g.scale / 0.5 - 1) < 0.05
    assert abs(g.gross_fraction - 0.05) < 0.015
    assert abs(g.gate / (math.sqrt(CHI2_2DOF_999) * g.scale) - 1) < 0.1
    assert np.sum(gross > g.gate) >= 97 and np.sum(inl > g.gate) <= 6


def test_heavy_tailed_inliers_get_a_wider_gate_than_the_median_sigma_gives():
    rng = np.random.default_rng(4)
    norms = _student_norms(rng, 2000, 2.0, 0.1)
    median_sigma = float(np.median(norms)) / math.sqrt(2 * math.log(2))
    g = mixture_gate(norms, 0, median_sigma, AREA)
    assert g.dof <= 3 and not g.fallback
    # the chi-square gate at the median's sigma cuts the tail: about 5 % of these inliers
    assert np.mean(norms > math.sqrt(CHI2_2DOF_999) * median_sigma) > 0.03
    assert np.mean(norms > g.gate) < 0.005


def test_too_few_norms_fall_back_to_the_chi2_gate():
    g = mixture_gate(np.full(5, 0.3), 0, 0.4, AREA)
    assert g.fallback and g.gate == math.sqrt(CHI2_2DOF_999) * 0.4


def _board_capture(seed: int, dof: float, gross: float = 0.0
                   ) -> tuple[ObservationSet, set[tuple[str, str]]]:
    """20 mirror views of a 7x5-corner board, corner errors Student t (scale 0.1 px), a
    fraction replaced by random pixels; "auto" sigma. Returns the set and the gross ones."""
    rng = np.random.default_rng(seed)
    j, i = np.mgrid[0:5, 0:7]
    board = np.column_stack([0.03 * i.ravel(), 0.03 * j.ravel(), np.zeros(35)])
    sc = simulate(rng, n_images=20, pixel_sigma=0.0, points_in_base=board, rotation_deg=28)
    images, planted = [], set()
    for k, o in enumerate(sc.observations):
        name, px = f"sim_{k:04d}", np.array(list(o.values()))
        px = px + rng.normal(scale=0.1, size=px.shape) / np.sqrt(
            rng.chisquare(dof, size=(len(px), 1)) / dof)
        bad = rng.uniform(size=len(px)) < gross
        px[bad] = rng.uniform([0, 0], [sc.camera.width, sc.camera.height], (int(bad.sum()), 2))
        planted |= {(name, pid) for pid, b in zip(o, bad, strict=True) if b}
        images.append((name, list(o), px))
    return ObservationSet.from_arrays(sc.camera, sc.points_in_base, images,
                                      pixel_sigma=None, units="m"), planted


def test_heavy_tailed_corners_are_not_outliers():
    # a chi-square gate at the median-based sigma flagged 6.6 % of these clean corners
    res = calibrate(_board_capture(1, 2.0)[0])
    assert len(res.data.outliers) <= 0.01 * 700
    gate = res.sigmas.gate
    assert gate is not None and gate.dof <= 4 and not gate.fallback
    # the covariance's sigma is the a posteriori one over the inliers, tail included
    assert res.sigmas.used == res.sigmas.a_posteriori > 1.3 * res.sigmas.robust
    entry = result_dict(res)["outlier_gate"]
    assert entry["gate_px"] == gate.gate and entry["dof"] == gate.dof


def test_gross_errors_among_heavy_tailed_corners_are_found():
    obs, planted = _board_capture(2, 3.0, gross=0.05)
    res = calibrate(obs)
    flagged = set(res.data.outliers)
    assert len(planted) > 20 and planted <= flagged
    assert len(flagged - planted) <= 0.01 * 700
