"""SLAM helpers: a mirror fitted from a rough cam_from_base respects cheirality."""

import gtsam
import numpy as np

from mirror_factors import add_mirror_image, initial_mirror, normal_distance_from_plane
from mirror_factors.core.geometry import transform_points
from mirror_factors.core.simulation import perturbed, simulate


def test_initial_mirror_from_rough_guesses_faces_the_camera():
    sc = simulate(np.random.default_rng(0), n_images=40)
    cal = sc.camera.calibration()
    rng = np.random.default_rng(1)
    pts = np.array(list(sc.points_in_base.values()))
    fitted = 0
    for obs in sc.observations:
        guess = perturbed(sc.cam_from_base, rng, 20.0, 0.2)
        plane = initial_mirror(guess, np.array(list(obs.values())), pts, cal)
        if plane is None:
            continue
        fitted += 1
        n, d = normal_distance_from_plane(plane)
        p = transform_points(guess, pts)
        assert d > 0 and np.all(p @ n < d)  # camera and points on the mirror's front side
    assert fitted >= 30


def test_add_mirror_image_without_a_fit_says_what_to_do():
    sc = simulate(np.random.default_rng(2), n_images=3)
    cal = sc.camera.calibration()
    pts = np.array(list(sc.points_in_base.values()))
    values = gtsam.Values()
    # a guess that puts the points behind the camera: no mirror can explain them
    values.insert(0, gtsam.Pose3(gtsam.Rot3.Ypr(0.0, np.pi, 0.0), np.array([0, 0, -1.0])))
    graph = gtsam.NonlinearFactorGraph()
    try:
        add_mirror_image(graph, values, np.array(list(sc.observations[0].values())), pts, cal,
                         gtsam.noiseModel.Isotropic.Sigma(2, 1.0), 0, 1)
    except ValueError as e:
        assert "improve that guess" in str(e)
    else:
        n, d = normal_distance_from_plane(values.atOrientedPlane3(1))
        assert d > 0
