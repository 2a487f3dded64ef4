"""The README's and the docs pages' snippets run as written, in the order a reader meets them.

Each page's fenced blocks are taken in document order: ``python`` blocks run (one scope per
page, so a later block may use an earlier one's names), ``json`` blocks of an observation or
fiducials file are validated by the readers ``mirror-calib`` uses, and ``bash`` blocks are a
command sequence run from a scratch copy of the repository's root (its ``mirror_factors``
and ``docs`` folders linked in). A command runs for real (exit status 0 or 3, its outputs
written) unless it is one of the page's slow ones or needs a file that only a slow one would
have made; those are checked without running: the arguments parse, every input exists or
is made by an earlier line, and no output exists already (which would stop a reader with
"exists"). ``text`` blocks are shown, not run.
"""

from __future__ import annotations

import json
import os
import re
import shlex
from pathlib import Path

import gtsam
import numpy as np
import pytest

from mirror_factors import parse_observations
from mirror_factors.apps.cli import build_parser, main
from mirror_factors.frontend.fiducials import parse_fiducials

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"
DOCS = ROOT / "docs"
PAGES = [README, *sorted(DOCS.glob("*.md"))]
BLOCK = re.compile(r"^```(\w+)\n(.*?)^```", flags=re.S | re.M)
OUTPUT_OPTIONS = ("-o", "--output", "--truth")
MAKES_ITS_FOLDER = {"report", "demo"}  # the other commands write into an existing folder
WRITES_INTO = {"study"}  # -o names an existing folder
# commands checked without running: the walkthrough runs detect and calibrate for real on
# the bundled data; report and study cost seconds each
SLOW = {"README.md": {"detect", "calibrate", "report", "study"},
        "calibrate-your-robot.md": {"report"}}


def blocks(page: Path) -> list[tuple[str, str]]:
    return BLOCK.findall(page.read_text())


class Sequence:
    """The state of a page's command sequence: files made for real or by a checked line."""

    def __init__(self, slow: set[str]) -> None:
        self.slow = slow
        self.made: set[Path] = set()  # outputs of lines checked without running

    def exists(self, path: str) -> bool:
        p = Path(os.path.normpath(path))
        return p.exists() or p in self.made or any(p in m.parents for m in self.made)

    def run(self, line: str) -> None:
        args = shlex.split(line, comments=True)
        if not args or line.startswith("python3 -m venv"):  # the install: what CI does
            return
        if args[:2] == ["mkdir", "-p"]:
            for folder in args[2:]:
                os.makedirs(folder, exist_ok=True)
            return
        assert args[0] == "mirror-calib", f"not a mirror-calib command: {line}"
        command = args[1]
        try:
            build_parser().parse_args(args[1:])
        except SystemExit:
            pytest.fail(f"the arguments do not parse: {line}")
        outputs = [args[i + 1] for i, a in enumerate(args[:-1]) if a in OUTPUT_OPTIONS]
        inputs = [a for a in args[2:] if "/" in a and a not in outputs]
        missing = [p for p in inputs if not self.exists(p)]
        assert not missing, f"{line}: made by no earlier line: {missing}"
        for out in outputs:
            if command in WRITES_INTO:
                assert self.exists(out), f"{line}: the folder {out} is made by no earlier line"
                continue
            assert not self.exists(out), f"{line}: {out} exists already (an earlier line)"
            if command not in MAKES_ITS_FOLDER:
                parent = str(Path(out).parent)
                assert self.exists(parent), f"{line}: the folder {parent} does not exist"
        real = all(Path(p).exists() for p in inputs)
        if command in self.slow or not real:
            self.made.update(Path(os.path.normpath(o)) for o in outputs)
            return
        rc = main(args[1:])
        assert rc in (0, 3), f"{line}: exit status {rc}"
        for out in outputs:
            assert Path(out).exists(), f"{line}: {out} not written"


def check_json(text: str, where: str) -> None:
    data = json.loads(text)
    if "images" in data:
        parse_observations(data, source=where)
    elif "aruco" in data or "first_frame" in data:
        parse_fiducials(data, where)


def run_page(page: Path, scratch: Path) -> dict:
    """Run ``page``'s blocks in order in ``scratch``; the python blocks' shared scope."""
    for name in ("mirror_factors", "docs"):
        (scratch / name).symlink_to(ROOT / name)
    scope: dict = {}
    seq = Sequence(SLOW.get(page.name, set()))
    cwd = os.getcwd()
    os.chdir(scratch)
    try:
        for kind, text in blocks(page):
            if kind == "python":
                exec(compile(text, str(page), "exec"), scope)  # noqa: S102
            elif kind == "json":
                check_json(text, page.name)
            elif kind == "bash":
                for line in text.splitlines():
                    seq.run(line)
    finally:
        os.chdir(cwd)
    return scope


def test_every_page_has_runnable_blocks():
    assert {p.name for p in PAGES} >= {"README.md", "formats.md", "how-it-works.md", "api.md",
                                       "evidence.md", "calibrate-your-robot.md"}
    kinds = {k for p in PAGES for k, _ in blocks(p)}
    assert kinds <= {"python", "json", "bash", "text"}, kinds


@pytest.mark.parametrize("page", [README, DOCS / "api.md", DOCS / "formats.md"],
                         ids=lambda p: p.name)
def test_snippets_run(page, tmp_path):
    scope = run_page(page, tmp_path)
    if "graph" in scope:
        assert isinstance(scope["graph"], gtsam.NonlinearFactorGraph)
        assert scope["graph"].size() >= 1


def test_walkthrough_runs_and_says_what_it_gets(tmp_path, capsys, monkeypatch):
    """The walkthrough from the bundled JPEGs to a URDF line, the focal-length remedy and the
    SLAM start; its figures and its covariance propagation checked."""
    scope = run_page(DOCS / "calibrate-your-robot.md", tmp_path)
    out = tmp_path / "out" / "robot"
    board = json.loads((out / "board_result.json").read_text())
    assert board["quality"] == "good" and board["units"] == "mm"
    # "from about [341, 12, 355] mm to [348, 12, 345] mm, beside the [348, 12, 347] mm"
    demo = json.loads((out / "demo" / "result_70.json").read_text())
    refit = json.loads((out / "result_70_opencv.json").read_text())
    assert demo["quality"] == "suspect" and refit["quality"] == "suspect"
    assert refit["camera"]["held"] == ["k2", "p1", "p2"]
    assert any("not determined over the whole image" in r for r in refit["quality_reasons"])
    for result, said in ((demo, [341, 12, 355]), (refit, [348, 12, 345]),
                         (board, [348, 12, 347])):
        assert np.abs(np.array(result["cam_from_base"]["translation"]) - said).max() < 0.6
    # the composition: a board point lands on the same camera point both ways
    p_board = np.array([0.1, 0.05, 0.0])
    via_body = scope["cam_from_body"].transformFrom(
        scope["body_from_board"].transformFrom(p_board))
    np.testing.assert_allclose(via_body, scope["cam_from_board"].transformFrom(p_board),
                               atol=1e-12)
    # the covariance Jacobian against central differences of [d_theta; d_t]
    cam_from_board, board_from_body = scope["cam_from_board"], scope["board_from_body"]

    def moved(d: np.ndarray) -> np.ndarray:
        T = gtsam.Pose3(gtsam.Rot3.Expmap(d[:3]) * cam_from_board.rotation(),
                        cam_from_board.translation() + d[3:]).compose(board_from_body)
        ref = scope["cam_from_body"]
        return np.r_[gtsam.Rot3.Logmap(T.rotation() * ref.rotation().inverse()),
                     T.translation() - ref.translation()]

    numeric = np.column_stack([(moved(1e-6 * e) - moved(-1e-6 * e)) / 2e-6 for e in np.eye(6)])
    np.testing.assert_allclose(scope["J"], numeric, atol=1e-7)
    # the URDF line is the inverse of cam_from_body
    printed = capsys.readouterr().out
    xyz = re.search(r'<origin xyz="([^"]+)"', printed).group(1)
    np.testing.assert_allclose([float(v) for v in xyz.split()],
                               scope["cam_from_body"].inverse().translation(), atol=1e-5)
    # the REP 103 camera link: its x (forward) is the optical z, its y (left) the optical -x
    R_link = scope["body_from_link"].rotation().matrix()
    R_cam = scope["body_from_cam"].rotation().matrix()
    np.testing.assert_allclose(R_link[:, 0], R_cam[:, 2], atol=1e-12)
    np.testing.assert_allclose(R_link[:, 1], -R_cam[:, 0], atol=1e-12)
    # "It ends within 1.5 mm of step 1's result" (its graph plain Gaussian on every point,
    # the calibration's robust on its inliers) ...
    calibrated = np.array(board["cam_from_base"]["translation"])
    solved = scope["solved"]
    assert solved.status.name == "CONVERGED"
    slam = solved.values.atPose3(scope["X"](0)).translation()
    assert np.linalg.norm(slam - calibrated) < 1.5
    # ... "and with [detect's first estimate] the same graph ends 55 mm away"
    code = next(t for k, t in blocks(DOCS / "calibrate-your-robot.md")
                if k == "python" and "analytic_solution" in t)
    refined = 'read_camera("out/robot/board_result.json").calibration()'
    assert refined in code
    monkeypatch.chdir(tmp_path)
    first: dict = {}
    exec(compile(code.replace(refined, "obs.camera.calibration()"), "first", "exec"), first)
    biased = first["solved"].values.atPose3(first["X"](0)).translation()
    assert 54.9 < np.linalg.norm(biased - calibrated) < 55.9


def test_commands_on_every_page_are_real_subcommands():
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    for page in PAGES:
        used = set(re.findall(r"mirror-calib (\w+)", page.read_text()))
        assert used <= set(sub.choices), (page.name, used - set(sub.choices))


def test_no_issue_numbers_in_the_pages():
    for page in PAGES:
        assert not re.search(r"\bissues? #?\d", page.read_text(), flags=re.I), page.name


def anchor(heading: str) -> str:
    """GitHub's anchor of a heading: lower case, punctuation dropped, spaces to hyphens."""
    return re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")


def test_links_between_pages_resolve():
    for page in PAGES:
        for target in re.findall(r"\]\(([^)\s]+)\)", page.read_text()):
            if re.match(r"\w+://", target):
                continue
            path, _, frag = target.partition("#")
            dest = (page.parent / path).resolve() if path else page
            assert dest.exists(), (page.name, target)
            if frag:
                headings = re.findall(r"^#+ (.*)$", dest.read_text(), flags=re.M)
                assert frag in {anchor(h) for h in headings}, (page.name, target)


def test_every_benchmark_has_its_figures_in_evidence():
    evidence = (DOCS / "evidence.md").read_text()
    missing = [b.name for b in sorted((ROOT / "benchmarks").glob("*.py"))
               if f"benchmarks/{b.name}" not in evidence]
    assert not missing, missing


def test_pages_write_different_files():
    """A reader following the README and then the walkthrough (or the other way) meets no
    "exists": no output is written by two pages."""
    seen: dict[str, str] = {}
    for page in PAGES:
        for kind, text in blocks(page):
            for line in text.splitlines() if kind == "bash" else ():
                args = shlex.split(line, comments=True)
                for i, a in enumerate(args[:-1]):
                    if a in OUTPUT_OPTIONS:
                        out = os.path.normpath(args[i + 1])
                        assert seen.setdefault(out, page.name) == page.name, (out, page.name)
