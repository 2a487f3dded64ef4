"""Per-point robust kernels: the vectorised ones against GTSAM's, inside the image factor."""

import gtsam
import numpy as np
import pytest
from conftest import CAMERAS
from factor_scenes import scene, values_for
from gtsam.symbol_shorthand import M, X

from mirror_factors import MirrorImageFactor


@pytest.mark.parametrize("name, k", [("cauchy", 2.3849), ("huber", 1.345)])
def test_vector_kernel_matches_gtsam_and_robust_factor_cost(name, k):
    from mirror_factors.core.kernels import VectorKernel

    vk = VectorKernel(name, k)
    u = np.array([0.0, 1e-4, 0.5, 1.3, 2.0, 7.5, 40.0])
    np.testing.assert_allclose(vk.loss(u), [vk.gtsam_kernel.loss(x) for x in u], rtol=1e-12)
    np.testing.assert_allclose(vk.weight(u), [vk.gtsam_kernel.weight(x) for x in u],
                               rtol=1e-12)
    cam = CAMERAS[4]
    cal = cam.calibration()
    sc, pts = scene(cam, 5)
    z = np.array(list(sc.observations[0].values()))
    z[1] += [30.0, -20.0]  # one gross outlier
    v = values_for(sc.cam_from_base, sc.mirrors[0])
    for kernel in (vk, vk.gtsam_kernel):
        f = MirrorImageFactor(z, gtsam.noiseModel.Isotropic.Sigma(2 * len(z), 1.5), X(0), M(0),
                              pts, cal, point_kernel=kernel)
        # the cost is the sum of the kernel's losses of the whitened point residuals
        plain = MirrorImageFactor(z, gtsam.noiseModel.Isotropic.Sigma(2 * len(z), 1.5), X(0),
                                  M(0), pts, cal)
        u_pts = np.linalg.norm(plain.unwhitenedError(v).reshape(-1, 2) / 1.5, axis=1)
        assert np.isclose(f.error(v), sum(vk.gtsam_kernel.loss(x) for x in u_pts))
        # and the linearisation is GTSAM's Robust reweighting of the plain one
        A, b = f.linearize(v).jacobian()
        A0, b0 = plain.linearize(v).jacobian()
        sw = np.repeat(np.sqrt([vk.gtsam_kernel.weight(x) for x in u_pts]), 2)
        np.testing.assert_allclose(A, sw[:, None] * A0, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(b, sw * b0, rtol=1e-9, atol=1e-9)
