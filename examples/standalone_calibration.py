"""1. Standalone calibration from an observation file, printing the summary.

    python examples/standalone_calibration.py [OBS.json]

Without a file, it simulates the paper's standard case (60 images, 1 px, 2% outliers) into a
temporary file first. Returns the result for the caller (tests use it).
"""

from __future__ import annotations

import json
import sys
import tempfile
from pathlib import Path

import numpy as np

from mirror_factors import CalibrationResult, calibrate, load_observations
from mirror_factors.calibration.results import summary
from mirror_factors.core.simulation import simulate


def main(argv: list[str] | None = None) -> CalibrationResult:
    argv = sys.argv[1:] if argv is None else argv
    with tempfile.TemporaryDirectory() as tmp:
        if argv:
            path = Path(argv[0])
        else:
            scenario = simulate(np.random.default_rng(7), n_images=60, outlier_fraction=0.02)
            path = Path(tmp) / "observations.json"
            path.write_text(json.dumps(scenario.observation_set().to_dict()))
        obs = load_observations(path)
        result = calibrate(obs)
    print(summary(result))
    return result


if __name__ == "__main__":
    main()
