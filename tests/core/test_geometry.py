import gtsam
import numpy as np

from mirror_factors.core.geometry import (
    mirror_matrix,
    normal_distance_from_plane,
    plane_from_normal_distance,
    pose_error,
    reflect_points,
    reflection_matrix,
    tangent_to_camera_frame,
)


def test_reflection_is_involutive_and_fixes_the_plane(rng):
    for _ in range(20):
        n = rng.normal(size=3)
        n /= np.linalg.norm(n)
        d = rng.uniform(0.1, 2.0)
        p = rng.normal(size=(10, 3))
        np.testing.assert_allclose(reflect_points(reflect_points(p, n, d), n, d), p, atol=1e-12)
        on_plane = p - (p @ n - d)[:, None] * n
        np.testing.assert_allclose(reflect_points(on_plane, n, d), on_plane, atol=1e-12)
        assert np.isclose(np.linalg.det(reflection_matrix(n)), -1.0)
        T = mirror_matrix(n, d)
        np.testing.assert_allclose(p @ T[:3, :3].T + T[:3, 3], reflect_points(p, n, d))


def test_plane_conversion_round_trip_and_orientation(rng):
    for _ in range(20):
        n = rng.normal(size=3)
        n /= np.linalg.norm(n)
        d = rng.uniform(0.1, 2.0)
        plane = plane_from_normal_distance(n, d)
        assert plane.distance() > 0  # camera on the positive side of the GTSAM plane
        n2, d2 = normal_distance_from_plane(plane)
        np.testing.assert_allclose(n2, n, atol=1e-12)
        assert np.isclose(d2, d)
        # The same plane given with the opposite orientation comes back the same way.
        n3, d3 = normal_distance_from_plane(plane_from_normal_distance(-n, -d))
        np.testing.assert_allclose(n3, n, atol=1e-12)
        assert np.isclose(d3, d)
        x = rng.normal(size=3)
        x = x - (x @ n - d) * n  # a point on the plane
        a, b, c, delta = plane.planeCoefficients()
        assert abs(np.dot([a, b, c], x) + delta) < 1e-12


def test_pose_error_matches_tangent_convention(rng):
    pose = gtsam.Pose3(gtsam.Rot3.Expmap(rng.normal(size=3)), rng.normal(size=3))
    xi = 1e-6 * rng.normal(size=6)
    truth = pose.retract(xi)
    np.testing.assert_allclose(pose_error(pose, truth), tangent_to_camera_frame(pose) @ xi,
                               atol=1e-11)


def test_unit3_bases_are_gtsams():
    from mirror_factors.core.geometry import unit3_bases

    rng = np.random.default_rng(8)
    m = np.vstack([rng.normal(size=(500, 3)),  # and the ties of the axis choice
                   [[0, 0, 1], [0, 1, 0], [1, 0, 0], [1, 1, 0], [1, 1, 1], [0, -1, -1]]])
    m /= np.linalg.norm(m, axis=1, keepdims=True)
    planes = [gtsam.OrientedPlane3(gtsam.Unit3(v), 1.0) for v in m]
    unit = np.array([p.planeCoefficients()[:3] for p in planes])
    expected = np.array([p.normal().basis() for p in planes])
    np.testing.assert_allclose(unit3_bases(unit), expected, rtol=0, atol=1e-15)


def test_camera_frame_covariance_makes_the_nees_of_pose_error_chi_square_6():
    """GTSAM's marginal (right tangent) converted to pose_error's camera-frame convention:
    the mean NEES over 30 simulated calibrations is that of a chi-square with 6 degrees of
    freedom (6, standard error ~0.6); with the raw marginal it is several times too large."""
    from gtsam.symbol_shorthand import M, X

    from mirror_factors import (
        BatchedGraph,
        MirrorImageFactor,
        camera_frame_covariance,
        levenberg_marquardt,
    )
    from mirror_factors.core.simulation import simulate

    right, raw = [], []
    for seed in range(30):
        sc = simulate(np.random.default_rng(seed), n_images=15, pixel_sigma=1.0)
        graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        values.insert(X(0), sc.cam_from_base)
        for j, obs in enumerate(sc.observations):
            z = np.array(list(obs.values()))
            pts = np.array([sc.points_in_base[i] for i in obs])
            graph.add(MirrorImageFactor(z, gtsam.noiseModel.Isotropic.Sigma(2 * len(z), 1.0),
                                        X(0), M(j), pts, sc.camera))
            values.insert(M(j), sc.mirrors[j])
        estimate = levenberg_marquardt(graph, values).values
        pose = estimate.atPose3(X(0))
        cov = BatchedGraph(graph).marginal_covariances(estimate, [X(0)])[X(0)]
        e = pose_error(pose, sc.cam_from_base)
        right.append(e @ np.linalg.solve(camera_frame_covariance(pose, cov), e))
        raw.append(e @ np.linalg.solve(cov, e))
    assert 4.0 < np.mean(right) < 8.5
    assert np.mean(raw) > 3 * np.mean(right)
