"""The README's Python snippets run as written, and its commands exist."""

import re
from pathlib import Path

import gtsam

from mirror_factors.apps.cli import build_parser

README = (Path(__file__).resolve().parent.parent / "README.md").read_text()


def test_python_snippets_run():
    blocks = re.findall(r"```python\n(.*?)```", README, flags=re.S)
    assert blocks
    for code in blocks:
        scope: dict = {}
        exec(compile(code, "README.md", "exec"), scope)  # noqa: S102
        if "graph" in scope:
            assert isinstance(scope["graph"], gtsam.NonlinearFactorGraph)
            assert scope["graph"].size() >= 1


def test_commands_in_readme_are_real_subcommands():
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    used = set(re.findall(r"mirror-calib (\w+)", README))
    assert used <= set(sub.choices), used - set(sub.choices)
