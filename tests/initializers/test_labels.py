"""Symmetric targets: each image's labelling settled by the geometry; the "auto" RANSAC gate
from the data; refusals that say what was found."""

import gtsam
import numpy as np
import pytest

from initializers import analytic_solution
from initializers.labels import relabelled
from mirror_factors import calibrate, pose_error
from mirror_factors.calibration.observations import parse_observations
from mirror_factors.core.cameras import Camera
from mirror_factors.core.simulation import simulate
from mirror_factors.errors import DegenerateGeometryError, InputError
from mirror_factors.frontend.targets import ChessboardTarget

CAM = Camera("PINHOLE", 1024, 768, (700.0, 700.0, 512.0, 384.0))
CHI2_6_999 = 22.46  # 99.9 % quantile of chi-square, 6 dof


def board_data(target: ChessboardTarget, n_images: int, seed: int, sigma: float = 0.5):
    """A board just behind the camera facing the mirror (a display on a robot), its pixels
    with ``sigma`` px noise; the observation file lists the board's turns."""
    rng = np.random.default_rng(seed)
    R = gtsam.Rot3.Expmap(np.radians(10.0) * rng.uniform(-1, 1, 3)) * gtsam.Rot3.Rx(np.pi)
    pts = target.points()
    t = np.array([rng.uniform(-0.05, 0.05), rng.uniform(-0.05, 0.05), -0.05])
    pose = gtsam.Pose3(R, t - R.matrix() @ pts.mean(axis=0))
    sc = simulate(rng, n_images=n_images, pixel_sigma=sigma, camera=CAM, points_in_base=pts,
                  rotation_deg=20.0, mirror_distance=0.6, cam_from_base=pose)
    data = sc.observation_set().to_dict()
    data["symmetries"] = target.symmetries()
    return data, sc


def turn_image(data, j: int, turn: dict[str, str]) -> None:
    """Write image j's labels turned (what a detector that picks the other turn writes)."""
    img = data["images"][j]
    img["observations"] = {turn.get(p, p): uv for p, uv in img["observations"].items()}


def inverse_index(symmetries: list[dict[str, str]], turn: dict[str, str]) -> int:
    """The label (1-based index into the symmetries) that undoes ``turn``."""
    back = {b: a for a, b in turn.items()}
    return 1 + symmetries.index(back)


@pytest.mark.parametrize("cols, rows, seed", [(7, 5, 0), (7, 5, 3), (6, 6, 1)])
def test_images_labelled_turned_are_settled_by_the_geometry(cols, rows, seed):
    """Two of five images written with the board turned (its colours cannot tell): the
    initializer finds which, and relabelled they match the truth."""
    target = ChessboardTarget(cols, rows, 0.03)
    data, sc = board_data(target, 5, seed)
    syms = target.symmetries()
    turns = {1: syms[0], 3: syms[-1]}
    for j, turn in turns.items():
        turn_image(data, j, turn)
    obs = parse_observations(data)
    init = analytic_solution(obs)
    assert init.labels == {f"sim_{j:04d}": inverse_index(syms, turn)
                           for j, turn in turns.items()}
    fixed = relabelled(obs, init.labels)
    for img, truth in zip(fixed.images, sc.observations, strict=True):
        np.testing.assert_allclose(img.pixels, [truth[p] for p in img.point_ids], atol=3.0)


def test_three_images_one_turned_is_not_a_geometry_failure():
    """The smallest set: 3 images, one turned. Without the symmetries no triplet solves
    and the refusal names that image and the likely mislabelling; with them it solves."""
    target = ChessboardTarget(7, 5, 0.03)
    data, sc = board_data(target, 3, seed=2)
    right = analytic_solution(parse_observations(data)).cam_from_base
    turn_image(data, 1, target.symmetries()[0])
    init = analytic_solution(parse_observations(data))
    assert init.labels == {"sim_0001": 1}
    e = pose_error(init.cam_from_base, right)  # as if the labels had been written right
    assert np.degrees(np.linalg.norm(e[:3])) < 0.1 and np.linalg.norm(e[3:]) < 1e-3
    del data["symmetries"]
    with pytest.raises(DegenerateGeometryError) as err:
        analytic_solution(parse_observations(data))
    text = str(err.value)
    assert "'sim_0001'" in text and "labelled" in text and "symmetries" in text
    assert "do not span two rotation axes" not in text  # the geometry is not at fault


def test_labels_as_given_where_nothing_is_turned():
    target = ChessboardTarget(7, 5, 0.03)
    data, _ = board_data(target, 4, seed=2)
    assert analytic_solution(parse_observations(data)).labels == {}


@pytest.mark.parametrize("change, message", [
    (lambda s: s[0].update(P1="P2"), "not a permutation"),
    (lambda s: s[0].update(Q9="P1"), "'Q9' is not a point known"),
    (lambda s: s.append({"P1": "P2", "P2": "P1"}), "composition"),
    (lambda s: s.append(dict(s[0])), "listed twice"),
    (lambda s: s.__setitem__(0, {}), "the identity"),
])
def test_malformed_symmetries_are_refused(change, message):
    data, _ = board_data(ChessboardTarget(7, 5, 0.03), 3, seed=0)
    change(data["symmetries"])
    with pytest.raises(InputError, match=message):
        parse_observations(data)


def test_a_symmetry_that_is_no_rigid_turn_is_refused():
    data, _ = board_data(ChessboardTarget(7, 5, 0.03), 3, seed=0)
    data["symmetries"] = [{"P1": "P2", "P2": "P1"}]  # swaps two neighbours: no rigid motion
    with pytest.raises(InputError, match="not a rigid turn"):
        analytic_solution(parse_observations(data))


def test_detect_writes_a_symmetric_boards_turns_for_calibrate(tmp_path):
    """detect's observation file of a board its colours cannot orient lists the turns; one
    whose colours can lists none."""
    from mirror_factors.frontend.detect import Detection, FrameDetection, observation_set

    for cols, rows, n_turns in [(7, 5, 1), (6, 6, 3), (7, 6, 0)]:
        target = ChessboardTarget(cols, rows, 0.03)
        points = {p: xyz.tolist() for p, xyz in zip(target.ids, target.points(), strict=True)}
        frame = FrameDetection("a", str(tmp_path / "a.png"),
                               {p: np.array([1.0 + k, 2.0]) for k, p in enumerate(target.ids)})
        det = Detection(points, [frame], symmetries=target.symmetries())
        data = observation_set(det, CAM, "auto", tmp_path)[0].to_dict()
        assert len(data.get("symmetries", [])) == n_turns
        assert len(parse_observations(data).symmetries) == n_turns


def test_calibrate_and_report_use_the_labels_the_geometry_chose():
    """calibrate on an image written turned: every image used, no outliers, the pose within
    its covariance; the result records the labels, and the report reprojects by them."""
    import json

    from mirror_factors.apps.report import reprojections
    from mirror_factors.calibration.results import result_dict

    target = ChessboardTarget(7, 5, 0.03)
    data, sc = board_data(target, 4, seed=0)
    turn_image(data, 2, target.symmetries()[0])
    obs = parse_observations(data)
    res = calibrate(obs)
    assert all(res.data.used) and not res.data.outliers and res.quality.verdict == "good"
    e = pose_error(res.cam_from_base, sc.cam_from_base)
    assert e @ np.linalg.solve(res.covariance, e) < CHI2_6_999
    result = json.loads(json.dumps(result_dict(res)))
    assert result["initializer"]["labels"] == {"sim_0002": 1}
    worst = max(np.nanmax(np.abs(r.observed - r.predicted)) for r in reprojections(result, obs))
    assert worst < 3.0  # px; the turned image reprojected unrelabelled is off by the board
    result["initializer"]["labels"] = {"sim_0002": 2}
    with pytest.raises(InputError, match="initializer.labels"):
        reprojections(result, obs)
