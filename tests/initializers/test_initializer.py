import numpy as np
import pytest

from initializers import analytic_solution
from initializers.reflected_pnp import least_median_scale
from initializers.rotations import average_rotations, quaternions_from_matrices, so3_exp
from mirror_factors.calibration.observations import parse_observations
from mirror_factors.core.geometry import normal_distance_from_plane, rotation_angle_deg
from mirror_factors.core.simulation import simulate
from mirror_factors.errors import DegenerateGeometryError


def test_quaternion_average_of_one_rotation_is_itself(rng):
    R = so3_exp(rng.normal(size=(50, 3)))
    for Ri in R:
        np.testing.assert_allclose(average_rotations(Ri[None]), Ri, atol=1e-12)
    q = quaternions_from_matrices(R)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0)


def test_exact_on_noiseless_minimal_data():
    """3 points, 3 images, many random geometries: exact to 1e-6."""
    for seed in range(40):
        rng = np.random.default_rng(seed)
        sc = simulate(rng, n_images=3, pixel_sigma=0.0)
        sol = analytic_solution(sc.observation_set(), seed=seed)
        assert rotation_angle_deg(sol.cam_from_base.rotation().matrix(),
                                  sc.cam_from_base.rotation().matrix()) < 1e-6
        np.testing.assert_allclose(sol.cam_from_base.translation(),
                                   sc.cam_from_base.translation(), atol=1e-6)
        for est, true in zip(sol.mirrors, sc.mirrors, strict=True):
            n1, d1 = normal_distance_from_plane(est)
            n2, d2 = normal_distance_from_plane(true)
            np.testing.assert_allclose(n1, n2, atol=1e-6)
            assert abs(d1 - d2) < 1e-6
        assert any("few images: 3 usable" in w and "nonlinearity" in w for w in sol.warnings)


def test_many_images_with_noise_is_close():
    sc = simulate(np.random.default_rng(5), n_images=200, pixel_sigma=1.0)
    sol = analytic_solution(sc.observation_set())
    assert rotation_angle_deg(sol.cam_from_base.rotation().matrix(),
                              sc.cam_from_base.rotation().matrix()) < 1.5
    assert np.linalg.norm(sol.cam_from_base.translation() - sc.cam_from_base.translation()) < 0.05
    assert sol.diagnostics.cluster_size > 50
    assert all(m is not None for m in sol.mirrors)


def _data(points, n_images=5, rotation_deg=30.0, one_axis=False, seed=0):
    rng = np.random.default_rng(seed)
    sc = simulate(rng, n_images=n_images, pixel_sigma=0.0, points_in_base=points,
                  rotation_deg=rotation_deg)
    data = sc.observation_set().to_dict()
    return data, sc


def test_collinear_points_are_rejected():
    data, _ = _data(np.array([[0, 0, 0], [0.1, 0, 0], [0.2, 0, 0], [0.05, 0.1, 0]]))
    data["points"]["P4"] = None  # leaves three collinear known points
    with pytest.raises(DegenerateGeometryError, match="non-collinear"):
        analytic_solution(parse_observations(data))


def test_too_few_images_are_rejected():
    data, _ = _data(None, n_images=3)
    data["images"] = data["images"][:2]
    with pytest.raises(DegenerateGeometryError, match="at least 3 usable images"):
        analytic_solution(parse_observations(data))


def test_mirror_rotating_about_one_axis_is_degenerate():
    from mirror_factors.core.geometry import plane_from_normal_distance, reflect_points
    from mirror_factors.core.simulation import DEFAULT_CAMERA, TRIANGLE

    data, sc = _data(None, n_images=6)
    pts = np.array([sc.cam_from_base.transformFrom(p) for p in TRIANGLE])
    for j, a in enumerate(np.radians([-20, -10, 0, 8, 15, 25])):  # all about the x axis
        n = np.array([0.0, -np.sin(a), np.cos(a)])
        plane = plane_from_normal_distance(n, 0.5)
        uv = DEFAULT_CAMERA.pixels_from_points(reflect_points(pts, n, 0.5))
        assert plane is not None
        data["images"][j]["observations"] = {f"P{i + 1}": uv[i].tolist() for i in range(3)}
    with pytest.raises(DegenerateGeometryError, match="two"):
        analytic_solution(parse_observations(data))


def test_relative_quaternion_log_equals_log_of_matrix_product():
    """The clustering's relative rotations by quaternion products equal so3_log(Ra Rb^T)."""
    from initializers.rotations import quaternion_log, relative_quaternions, so3_log

    rng = np.random.default_rng(1)
    Ra, Rb = so3_exp(rng.normal(size=(500, 3))), so3_exp(rng.normal(size=(500, 3)))
    expected = so3_log(Ra @ np.swapaxes(Rb, -1, -2))
    got = quaternion_log(relative_quaternions(quaternions_from_matrices(Ra),
                                              quaternions_from_matrices(Rb)))
    np.testing.assert_allclose(got, expected, atol=1e-12)


def test_mahalanobis_distances_solve_each_pair():
    """Eq. (17) by the unrolled Cholesky equals a solve per pair; NaN where the summed
    covariance is not positive definite."""
    from initializers.clustering import mahalanobis_distances
    from initializers.rotations import so3_log

    rng = np.random.default_rng(2)
    K = 40
    R, t = so3_exp(0.1 * rng.normal(size=(K, 3))), rng.normal(size=(K, 3))
    G = rng.normal(size=(K, 6, 6)) * np.exp(rng.uniform(-6, 0, size=(K, 1, 6)))
    cov = G @ np.swapaxes(G, -1, -2)  # SPD, condition numbers up to ~1e5
    L = mahalanobis_distances(R, t, cov)
    for a, b in [(0, 1), (3, 17), (39, 5), (20, 21)]:
        delta = np.concatenate([so3_log(R[a] @ R[b].T), t[a] - t[b]])
        expected = delta @ np.linalg.solve(cov[a] + cov[b], delta)
        assert L[a, b] == L[b, a]
        assert abs(L[a, b] - expected) <= 1e-9 * expected
    assert np.all(np.diag(L) == 0)
    cov[7] = -np.eye(6) * 10  # summed with any other: not positive definite
    L = mahalanobis_distances(R, t, cov)
    assert np.isnan(np.delete(L[7], 7)).all() and np.isfinite(np.delete(L, 7, 0)[:, :7]).all()


@pytest.mark.parametrize("degrees", [0.01, 1.0, 30.0, 44.9, 45.1, 89.0, 90.0])
def test_pair_axes_are_the_normals_cross_product(degrees):
    """Eq. (13): A_j A_k^T = H_j H_k rotates about n_j x n_k by twice the angle between the
    mirror normals, up to 180 deg (normals 90 deg apart)."""
    from initializers.triplets import pair_axes

    rng = np.random.default_rng(3)
    K = 50
    n0 = rng.normal(size=(K, 3))
    n0 /= np.linalg.norm(n0, axis=1, keepdims=True)
    perp = np.cross(n0, rng.normal(size=(K, 3)))
    perp /= np.linalg.norm(perp, axis=1, keepdims=True)
    a = np.radians(degrees)
    normals = np.stack([n0, np.cos(a) * n0 + np.sin(a) * perp, rng.normal(size=(K, 3))], 1)
    normals /= np.linalg.norm(normals, axis=-1, keepdims=True)
    R = so3_exp(rng.normal(size=(K, 3)))
    H = np.eye(3) - 2 * normals[..., :, None] * normals[..., None, :]  # (K, 3, 3, 3)
    A = (H @ R[:, None])[:, :, None]  # one candidate per image
    m = pair_axes(A)[0, 1][:, 0, 0]
    expected = np.cross(normals[:, 0], normals[:, 1])
    expected /= np.linalg.norm(expected, axis=1, keepdims=True)
    np.testing.assert_allclose(np.abs((m * expected).sum(axis=1)), 1.0, atol=1e-12)


def test_spectral_clusters_with_solutions_infinitely_far():
    """Distances of inf or NaN (summed covariances not positive definite) are no affinity:
    a solution with none to any other is a cluster of its own (it was once given an
    infinite local width, NaN affinities and a LinAlgError)."""
    from initializers.clustering import spectral_clusters

    rng = np.random.default_rng(4)
    X = np.vstack([rng.normal(size=(20, 6)), 100 + rng.normal(size=(8, 6))])
    L = ((X[:, None] - X[None]) ** 2).sum(-1) / 2  # Mahalanobis, both covariances I
    assert [len(g) for g in spectral_clusters(L.copy(), rng)] == [20, 8]
    L[25, :] = L[:, 25] = np.inf
    L[25, 25] = 0.0
    L[3, 7] = L[7, 3] = np.nan
    groups = spectral_clusters(L, rng)
    assert [sorted(g.tolist()) for g in groups] == [
        list(range(20)), [20, 21, 22, 23, 24, 26, 27], [25]]


def _board_auto(seed, sigma=1.5, k1=0.05):
    """A 9x6 board (3 cm) in 6 mirror poses seen by a 640x480 webcam, "auto" sigma, the
    pixels with ``sigma`` px noise and an unmodelled radial distortion ``k1`` (real corners
    through a real lens: 1-2 px from the model)."""
    from mirror_factors.core.cameras import Camera

    j, i = np.mgrid[0:6, 0:9]
    board = np.column_stack([0.03 * i.ravel(), 0.03 * j.ravel(), np.zeros(54)])
    cam = Camera("PINHOLE", 640, 480, (525.0, 525.0, 320.0, 240.0))
    sc = simulate(np.random.default_rng(seed), n_images=6, pixel_sigma=sigma,
                  points_in_base=board, camera=cam, rotation_deg=25)
    data = sc.observation_set().to_dict()
    data["pixel_sigma"] = "auto"
    c = np.array([320.0, 240.0])
    for img in data["images"]:
        for pid, uv in img["observations"].items():
            x = (np.array(uv) - c) / 525.0
            img["observations"][pid] = (c + 525.0 * x * (1 + k1 * x @ x)).tolist()
    return data, sc


@pytest.mark.parametrize("seed, stated", [(1, "auto"), (2, "auto"), (2, 0.3)])
def test_ransac_gate_is_estimated_from_the_data(seed, stated):
    """At 1.5 px and some unmodelled distortion the guessed gate for "auto" (max(4 x 0.5, 2)
    px), or a stated sigma far too small, set images aside; the gate from the residual
    scale of the images' best poses keeps them (a stated sigma's replacement is said)."""
    from mirror_factors import calibrate

    data, _ = _board_auto(seed)
    data["pixel_sigma"] = stated
    init = analytic_solution(parse_observations(data))
    assert init.diagnostics.rejected == {}
    scale = init.diagnostics.residual_scale_px
    assert 1.2 < scale < 2.2 and init.diagnostics.ransac_gate_px == pytest.approx(4 * scale)
    assert (stated == "auto") != any("stated pixel sigma's RANSAC gate" in w
                                     for w in init.warnings)
    assert all(calibrate(parse_observations(data)).data.used)


def test_the_estimated_gate_holds_for_six_point_targets():
    """Six fiducials an image, "auto" sigma: the least median of a P3P pose's 6 errors (3 of
    them its own sample's, zero) was 0.2 of the noise, the gate 4x that, and clean images
    were set aside (rendered ArUco plates: 3-5 of 10). The reweighted scale after it is the
    noise's."""
    plate = np.array([[0, 0, 0], [0.12, 0, 0], [0.24, 0, 0], [0, 0.1, 0], [0.12, 0.1, 0.02],
                      [0.24, 0.1, 0]], dtype=float)
    scales = []
    for seed in range(4):
        sc = simulate(np.random.default_rng(seed), n_images=10, pixel_sigma=0.5,
                      points_in_base=plate, rotation_deg=25)
        data = sc.observation_set().to_dict()
        data["pixel_sigma"] = "auto"
        init = analytic_solution(parse_observations(data))
        assert init.diagnostics.rejected == {}
        scales.append(init.diagnostics.residual_scale_px)
    assert 0.35 < np.median(scales) < 0.7, scales


def test_an_image_of_random_pixels_is_set_aside_saying_why():
    """RANSAC at the estimated gate still refuses an image no pose explains, and says at
    which gate and how far its own best pose leaves its points."""
    data, _ = _board_auto(0, sigma=0.5, k1=0.0)
    rng = np.random.default_rng(3)
    for pid in data["images"][4]["observations"]:
        data["images"][4]["observations"][pid] = [float(rng.uniform(0, 640)),
                                                  float(rng.uniform(0, 480))]
    init = analytic_solution(parse_observations(data))
    why = init.diagnostics.rejected["sim_0004"]
    assert list(init.diagnostics.rejected) == ["sim_0004"]
    assert "within" in why and "residual scale" in why
    assert init.diagnostics.ransac_gate_px < 4.0  # from the good images: 4 x ~0.55 px


def test_too_few_usable_images_names_each_one_set_aside_with_its_residuals():
    data, _ = _board_auto(0, sigma=0.5, k1=0.0)
    data["images"] = data["images"][:4]
    rng = np.random.default_rng(4)
    for img in data["images"][2:]:
        for pid in img["observations"]:
            img["observations"][pid] = [float(rng.uniform(0, 640)), float(rng.uniform(0, 480))]
    with pytest.raises(DegenerateGeometryError) as err:
        analytic_solution(parse_observations(data))
    text = str(err.value)
    assert "have 2" in text and "2 image(s) no pose on which half of its points agree" in text
    assert "median residual scale of the images' best poses" in text
    assert "sim_0002: " in text and " px" in text  # each one's own residual scale


@pytest.mark.parametrize("k", [6, 8, 40])
def test_the_least_median_residual_scale_is_the_pixel_sigma_for_few_points(k):
    """An image of k planar points with Gaussian pixel noise: its residual scale (the
    estimated RANSAC gate's unit) is near the noise's sigma whatever k. Scored on all k
    points, the three each P3P pose is solved from sit on it exactly: 6 points gave 0.2
    sigma, and images of 6 fiducials were set aside by a gate under their own noise."""
    rng = np.random.default_rng(0)
    sigma = 1e-3
    ratios = []
    for _ in range(40):
        points = np.column_stack([rng.uniform(-0.2, 0.2, (k, 2)), np.zeros(k)])
        xy = points[:, :2] / 1.5 + rng.normal(0.0, sigma, (k, 2))
        ratios.append(least_median_scale(points, xy, rng) / sigma)
    assert 0.8 < np.median(ratios) < 1.5
