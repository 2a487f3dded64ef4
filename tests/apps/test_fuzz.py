"""Property-based fuzzing of every input format and of the command line (hypothesis).

Every generated input ends in exit 0 or 3 with a valid result, or exit 2 with one line
``error: ...`` and no output file; never a traceback (exit 1 is the CLI's internal-error
path), never a partial or clobbered file. CI runs a bounded number of examples; set
``FUZZ_EXAMPLES`` (or run ``python benchmarks/fuzz_long.py``) for a longer run.
"""

import json
import os
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mirror_factors.apps.cli import main
from mirror_factors.core.simulation import simulate

EXAMPLES = int(os.environ.get("FUZZ_EXAMPLES", "40"))
SETTINGS = settings(max_examples=EXAMPLES, deadline=None, derandomize=True,
                    suppress_health_check=[HealthCheck.function_scoped_fixture,
                                           HealthCheck.too_slow])

BASE = simulate(np.random.default_rng(0), n_images=8, pixel_sigma=0.5).observation_set().to_dict()

# JSON integers have no bound: beyond the float range too
big_integers = st.sampled_from([10**400, -10**400, 2**64, 2**63])
json_values = st.recursive(
    st.none() | st.booleans() | st.integers(-10**6, 10**6) | big_integers
    | st.floats(allow_nan=True, allow_infinity=True) | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=4), inner,
                                                                 max_size=4),
    max_leaves=8)


def paths(obj, prefix=()):
    """Every path into a JSON document."""
    yield prefix
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from paths(v, prefix + (k,))
    elif isinstance(obj, list):
        for i, v in enumerate(obj[:3]):
            yield from paths(v, prefix + (i,))


ALL_PATHS = list(paths(BASE))


def mutate(doc, path, action, value):
    doc = json.loads(json.dumps(doc))
    if not path:
        return value if action != "keep" else doc
    parent = doc
    for k in path[:-1]:
        parent = parent[k]
    key = path[-1]
    if action == "delete":
        parent.pop(key) if isinstance(parent, dict) else parent.pop(key)
    elif action == "replace":
        parent[key] = value
    elif action == "extra" and isinstance(parent, dict):
        parent[f"{key}_extra"] = value
    return doc


def run_cli(argv, capsys):
    try:
        code = main(argv)
    except SystemExit as e:  # argparse's own exit for usage errors
        code = e.code
    out = capsys.readouterr()
    return code, out


def check_outcome(code, out, result: Path):
    assert code in (0, 2, 3), (code, out.err)
    if code == 2:
        lines = [ln for ln in out.err.splitlines() if ln.strip()]
        assert len(lines) == 1 and lines[0].startswith("error: "), out.err
        assert not result.exists()
    else:
        data = json.loads(result.read_text())
        assert data["quality"] in ("good", "suspect")
        assert (code == 3) == (data["quality"] == "suspect")
    assert "Traceback" not in out.err
    assert not list(result.parent.glob(".*.tmp"))


@SETTINGS
@given(path=st.sampled_from(ALL_PATHS), action=st.sampled_from(["replace", "delete", "extra"]),
       value=json_values)
def test_observation_file_fuzz(tmp_path, capsys, path, action, value):
    doc = mutate(BASE, path, action, value)
    obs = tmp_path / "obs.json"
    obs.write_text(json.dumps(doc))
    result = tmp_path / "res.json"
    result.unlink(missing_ok=True)
    code, out = run_cli(["calibrate", str(obs), "-o", str(result)], capsys)
    check_outcome(code, out, result)


NUMBER_PATHS = [p for p in ALL_PATHS if p and p[0] != "images" or p[:2] == ("images", 0)]


@pytest.mark.parametrize("big", [10**400, -10**400])
def test_integers_beyond_the_float_range_anywhere(tmp_path, capsys, big):
    """Every number of the file (those of one image) in turn replaced by a huge integer."""
    def number_at(path):
        v = BASE
        for k in path:
            v = v[k]
        return isinstance(v, (int, float)) and not isinstance(v, bool)

    result = tmp_path / "res.json"
    for path in [p for p in NUMBER_PATHS if number_at(p)]:
        obs = tmp_path / "obs.json"
        obs.write_text(json.dumps(mutate(BASE, path, "replace", big)))
        result.unlink(missing_ok=True)
        code, out = run_cli(["calibrate", str(obs), "-o", str(result)], capsys)
        assert code == 2, (path, code, out.err)
        check_outcome(code, out, result)


@SETTINGS
@given(text=st.text(max_size=300))
def test_observation_file_as_any_text(tmp_path, capsys, text):
    obs = tmp_path / "obs.json"
    obs.write_text(text)
    result = tmp_path / "res.json"
    result.unlink(missing_ok=True)
    code, out = run_cli(["calibrate", str(obs), "-o", str(result)], capsys)
    check_outcome(code, out, result)


CAMERA_KEYS = ["camera_matrix", "K", "distortion_coefficients", "D", "image_width",
               "image_height", "width", "height", "distortion_model", "model", "params",
               "cam0", "camera_model", "intrinsics", "resolution", "distortion_coeffs"]


@SETTINGS
@given(doc=st.dictionaries(st.sampled_from(CAMERA_KEYS), json_values, max_size=6),
       suffix=st.sampled_from([".json", ".yaml", ".txt"]))
def test_camera_file_fuzz(tmp_path, capsys, doc, suffix):
    from mirror_factors.errors import InputError
    from mirror_factors.io.camera_files import read_camera

    f = tmp_path / f"cam{suffix}"
    if suffix == ".txt":
        f.write_text(" ".join(str(v) for v in doc.values()) + "\n")
    else:
        f.write_text(json.dumps(doc))  # JSON is YAML too
    try:
        cam = read_camera(f)
    except InputError as e:
        assert "\n" not in str(e)
    else:
        assert cam.width > 0 and all(np.isfinite(cam.params))


@SETTINGS
@given(doc=st.dictionaries(st.sampled_from(["points", "first_frame", "aruco"]), json_values,
                           max_size=3))
def test_fiducials_file_fuzz(tmp_path, doc):
    from mirror_factors.errors import InputError
    from mirror_factors.frontend.fiducials import parse_fiducials

    try:
        fid = parse_fiducials(doc, "f.json")
    except InputError as e:
        assert "\n" not in str(e)
    else:
        assert len(fid.first_frame) >= 3 or fid.aruco is not None


@pytest.fixture(scope="module")
def solved(tmp_path_factory):
    folder = tmp_path_factory.mktemp("solved")
    (folder / "obs.json").write_text(json.dumps(BASE))
    assert main(["calibrate", str(folder / "obs.json"), "-o", str(folder / "res.json")]) in (0, 3)
    return folder, json.loads((folder / "res.json").read_text())


@SETTINGS
@given(data=st.data())
def test_result_file_fuzz_for_report(tmp_path, capsys, solved, data):
    folder, result = solved
    path = data.draw(st.sampled_from(list(paths(result))[:60]))
    doc = mutate(result, path, data.draw(st.sampled_from(["replace", "delete"])),
                 data.draw(json_values))
    res = tmp_path / "res.json"
    res.write_text(json.dumps(doc))
    out_dir = tmp_path / "rep"
    code, out = run_cli(["report", str(res), str(folder / "obs.json"), "-o", str(out_dir),
                         "--force"], capsys)
    assert code in (0, 2), out.err
    if code == 2:
        lines = [ln for ln in out.err.splitlines() if ln.strip()]
        assert len(lines) == 1 and lines[0].startswith("error: "), out.err


@pytest.mark.parametrize("path", [("cam_from_base", "translation", 0),
                                  ("cam_from_base", "rotation", 0, 0),
                                  ("mirrors", 0, "normal", 1), ("mirrors", 0, "distance")])
def test_report_of_a_result_with_a_huge_integer(tmp_path, capsys, solved, path):
    folder, result = solved
    res = tmp_path / "res.json"
    res.write_text(json.dumps(mutate(result, path, "replace", 10**400)))
    code, out = run_cli(["report", str(res), str(folder / "obs.json"), "-o",
                         str(tmp_path / "rep")], capsys)
    lines = [ln for ln in out.err.splitlines() if ln.strip()]
    assert code == 2 and len(lines) == 1 and lines[0].startswith(f"error: {res}: "), out.err


@pytest.mark.parametrize("key, value, code", [("quality_reasons", True, 0),
                                             ("warnings", 3, 0), ("points", True, 2),
                                             ("points", [1, 2], 2)])
def test_report_of_a_result_with_odd_field_types(tmp_path, capsys, solved, key, value, code):
    """Found by the long fuzz run: a boolean for quality_reasons was an internal error."""
    folder, result = solved
    res = tmp_path / "res.json"
    res.write_text(json.dumps({**result, key: value}))
    got, out = run_cli(["report", str(res), str(folder / "obs.json"), "-o",
                        str(tmp_path / "rep")], capsys)
    assert got == code, out.err
    if code == 2:
        assert out.err.startswith(f"error: {res}: ") and out.err.count("\n") == 1


FLAGS = ["--robust", "--seed", "--init-only", "--force", "--refine-intrinsics", "-o",
         "--images", "--sigma", "--outliers", "--unknown", "--truth"]
VALUES = st.sampled_from(["auto", "none", "-5", "0", "1e300", "nan", "focal", "x", "3",
                          "0.3", "", "focal,zoom"])


@SETTINGS
@given(command=st.sampled_from(["calibrate", "simulate"]),
       args=st.lists(st.one_of(st.sampled_from(FLAGS), VALUES), max_size=6))
def test_cli_arguments_fuzz(tmp_path, capsys, command, args):
    obs = tmp_path / "obs.json"
    obs.write_text(json.dumps(BASE))
    before = obs.read_text()
    argv = [command, *([str(obs)] if command == "calibrate" else []), *args]
    for i in range(1, len(argv)):  # keep every output inside tmp_path
        if argv[i - 1] in ("-o", "--truth"):
            argv[i] = str(tmp_path / f"o{i}.json")
    code, out = run_cli(argv, capsys)
    assert code in (0, 2, 3), (argv, code, out.err)
    if code == 2:
        lines = [ln for ln in out.err.splitlines() if ln.strip()]
        assert len(lines) == 1 and lines[0].startswith("error: "), out.err
    assert obs.read_text() == before  # the input is never clobbered
