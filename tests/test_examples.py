"""Every example runs, quickly, and reaches the accuracy it claims."""

import importlib.util
import sys
from pathlib import Path

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


def load(name):
    spec = importlib.util.spec_from_file_location(name, EXAMPLES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


def test_standalone(capsys):
    result = load("standalone_calibration").main([])
    assert "cam_from_base" in capsys.readouterr().out
    assert result.data.reprojection_rms_px < 1.5 and len(result.data.outliers) >= 1


def test_robot_isam2():
    example = load("robot_isam2")
    out = example.main(steps=12, verbose=False)
    assert out["rot_deg"] < out["initial_rot_deg"]  # the incremental solve improves it
    assert out["rot_deg"] < 1.0 and out["trans_m"] < 0.02
    # isam2_params + isam2_relinearize reach the batch optimum; GTSAM's defaults do not
    assert out["graph_error"] < out["batch_graph_error"] * (1 + 1e-4)
    loose = example.main(steps=12, verbose=False, threshold=0.1, settle=False)
    assert loose["graph_error"] > 1.1 * out["batch_graph_error"]


def test_two_cameras():
    out = load("two_cameras").main(images=(5, 30), verbose=False)
    assert out[30]["rot_deg"] < 0.6 and out[30]["trans_m"] < 0.03
    assert out[30]["sigma3_trans_m"] < out[5]["sigma3_trans_m"]
    assert all(v["nees"] < 25 for v in out.values())  # consistent with its covariance


def test_body_reconstruction():
    out = load("body_reconstruction").main(n_images=60, verbose=False)
    assert out["points"] == 5 and out["rms_m"] < 0.01
    assert 0.2 < out["mean_nees"] < 12
