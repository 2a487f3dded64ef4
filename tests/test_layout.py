"""The package layers import only what the README's layout table allows."""

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
THIRD_PARTY = {"gtsam", "numpy", "pycolmap", "cv2", "scipy", "matplotlib", "tqdm", "rosbags"}
# layer -> the project packages and third-party modules its modules may import
ALLOWED = {
    "mirror_factors.core": ({"mirror_factors.core", "mirror_factors.errors"},
                            {"gtsam", "numpy", "pycolmap"}),
    "initializers": ({"initializers", "mirror_factors.core", "mirror_factors.errors"},
                     {"gtsam", "numpy", "cv2"}),
    "mirror_factors.io": ({"mirror_factors.io", "mirror_factors.core", "mirror_factors.errors"},
                          {"numpy", "cv2", "pycolmap"}),
    "mirror_factors.calibration": ({"mirror_factors.calibration", "mirror_factors.core",
                                    "mirror_factors.__version__",
                                    "mirror_factors.io", "mirror_factors.errors",
                                    "initializers"}, {"gtsam", "numpy"}),
    "mirror_factors.frontend": ({"mirror_factors.frontend", "mirror_factors.core",
                                 "mirror_factors.io", "mirror_factors.errors", "initializers",
                                 "mirror_factors.calibration.observations"},
                                {"numpy", "cv2", "matplotlib", "rosbags"}),
}


def imports(path: Path) -> set[str]:
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            # the top-level package: only its __version__ is not a layer of its own
            found |= ({f"mirror_factors.{a.name}" for a in node.names}
                      if node.module == "mirror_factors" else {node.module})
    return found


def allowed(name: str, project: set[str], third: set[str]) -> bool:
    top = name.split(".")[0]
    if top in ("mirror_factors", "initializers"):
        return any(name == p or name.startswith(p + ".") for p in project)
    return top not in THIRD_PARTY or top in third


def test_layers_import_only_what_they_may():
    bad = []
    for layer, (project, third) in ALLOWED.items():
        folder = ROOT.joinpath(*layer.split("."))
        for path in sorted(folder.glob("*.py")):
            for name in imports(path):
                if not allowed(name, project, third):
                    bad.append(f"{path.relative_to(ROOT)} imports {name}")
    assert not bad, bad


def test_no_module_reads_private_names_of_another():
    bad = []
    for path in sorted([*ROOT.glob("mirror_factors/**/*.py"), *ROOT.glob("initializers/*.py"),
                        *ROOT.glob("benchmarks/*.py"), *ROOT.glob("examples/*.py")]):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.module:
                package = str(path.parent.relative_to(ROOT)).replace("/", ".")
                own = package in (node.module, node.module.rsplit(".", 1)[0])
                for a in node.names:
                    if a.name.startswith("_") and not a.name.startswith("__") and not own:
                        bad.append(f"{path.relative_to(ROOT)}: {node.module}.{a.name}")
            if isinstance(node, ast.Attribute) and node.attr.startswith("_") \
                    and not node.attr.startswith("__"):
                base = node.value
                if not (isinstance(base, ast.Name) and base.id in ("self", "cls")):
                    bad.append(f"{path.relative_to(ROOT)}:{node.lineno}: .{node.attr}")
    assert not bad, bad


def test_no_function_is_over_80_lines():
    """Small functions with one job each; only the declarative argument parser is long."""
    long = []
    for path in sorted([*ROOT.glob("mirror_factors/**/*.py"), *ROOT.glob("initializers/*.py")]):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                lines = node.end_lineno - node.lineno + 1
                if lines > 80 and node.name != "build_parser":
                    long.append(f"{path.relative_to(ROOT)}: {node.name} ({lines} lines)")
    assert not long, long
