"""A long run of the property-based fuzz suite (tests/apps/test_fuzz.py).

    python benchmarks/fuzz_long.py --examples 2000

CI runs 40 examples per property; this runs as many as asked and prints pytest's summary.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
from pathlib import Path


def main() -> None:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--examples", type=int, default=1000)
    a = p.parse_args()
    root = Path(__file__).resolve().parent.parent
    env = dict(os.environ, FUZZ_EXAMPLES=str(a.examples))
    sys.exit(subprocess.call([sys.executable, "-m", "pytest", "-q",
                              str(root / "tests" / "apps" / "test_fuzz.py")], env=env))


if __name__ == "__main__":
    main()
