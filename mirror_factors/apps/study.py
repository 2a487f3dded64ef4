"""The paper's simulation study (Section 4), extended: accuracy, CRB, honesty, convergence.

Four sweeps around the standard case (3 points on a 20 x 20 x 20*sqrt(2) cm triangle, 200
images, mirror 0.5 m, +-30 deg about two axes, 1 px): pixel noise, number of images, mirror
distance, rotation range. Every trial draws a new geometry from its own seed (sweep, value,
trial), so a run is reproducible bit for bit whatever the number of worker processes.

Per trial: errors of the analytical solution and of the MLE (``calibrate`` with
``robust="none"``: the data have no outliers), the Cramer-Rao bound (inverse Fisher
information at the truth, mirrors marginalised), the NEES of the MLE with its reported
covariance, LM iterations from the analytical start and from a naive start (the true pose
turned by 30 deg about a random axis and moved by 20 cm, mirrors fronto-parallel at the
nominal distance), and whether each start reached the global minimum (a cost no higher than
that of LM started at the truth).
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import gtsam
import numpy as np
from gtsam.symbol_shorthand import K, M, X

from mirror_factors.apps.plotting import pyplot, save
from mirror_factors.calibration.problem import Problem, build_batched, build_graph
from mirror_factors.core.geometry import (
    plane_from_normal_distance,
    pose_error,
    tangent_to_camera_frame,
)
from mirror_factors.core.intrinsics import IntrinsicsModel
from mirror_factors.core.optimize import levenberg_marquardt
from mirror_factors.core.simulation import Scenario, perturbed, simulate
from mirror_factors.errors import DegenerateGeometryError

STANDARD: dict[str, float] = {"pixel_sigma": 1.0, "n_images": 200, "mirror_distance": 0.5,
                              "rotation_deg": 30.0}


@dataclass(frozen=True)
class Sweep:
    key: str  # the simulate() argument varied
    label: str
    values: tuple[float, ...]
    log_x: bool = False


SWEEPS: dict[str, Sweep] = {
    "noise": Sweep("pixel_sigma", "pixel noise sigma (px)", (0.25, 0.5, 1.0, 1.5, 2.0)),
    "images": Sweep("n_images", "number of images", (3, 5, 10, 20, 50, 100, 200, 500, 1000),
                    log_x=True),
    "distance": Sweep("mirror_distance", "mirror distance (m)",
                      (0.3, 0.5, 0.75, 1.0, 1.25, 1.5)),
    "rotation": Sweep("rotation_deg", "mirror rotation range (+- deg)", (5, 10, 20, 30, 45)),
}


def scenario_graph(sc: Scenario, intrinsics: Sequence[str] = ()
                   ) -> tuple[gtsam.NonlinearFactorGraph, gtsam.Values]:
    """The Gaussian factor graph of a simulated scene (the pipeline's own graph, every
    observation active), and its true values; ``intrinsics`` (groups of camera parameters)
    makes those parameters a variable ``K(0)`` too."""
    problem, truth = _scenario_problem(sc, intrinsics)
    return build_graph(problem, None, truth), truth


def _scenario_problem(sc: Scenario, intrinsics: Sequence[str]) -> tuple[Problem, gtsam.Values]:
    truth = sc.values()
    problem = Problem.of(sc.observation_set())
    if intrinsics:
        problem = replace(problem, intrinsics=IntrinsicsModel(sc.camera, intrinsics))
        truth.insert(K(0), problem.intrinsics.initial())
    return problem, truth


def cramer_rao(sc: Scenario, intrinsics: Sequence[str] = ()) -> np.ndarray:
    """6x6 bound for ``[d_theta; d_t]`` (camera frame) at the scene's pixel sigma: inverse
    Fisher information at the truth with every mirror (and the free ``intrinsics``)
    marginalised, by ``gtsam.Marginals``."""
    problem, truth = _scenario_problem(sc, intrinsics)
    # GTSAM's elimination of the linearised graph (not the pipeline's bulk elimination),
    # from terms: a study of thousands of trials would keep every factor object it made
    marginals = build_batched(problem, None).marginals(truth)
    J = tangent_to_camera_frame(sc.cam_from_base)
    return J @ marginals.marginalCovariance(X(0)) @ J.T


def naive_start(sc: Scenario, seed: int, distance: float) -> gtsam.Values:
    values = gtsam.Values()
    values.insert(X(0), perturbed(sc.cam_from_base, np.random.default_rng(10_000 + seed),
                                  30.0, 0.2))
    for j in range(len(sc.mirrors)):
        values.insert(M(j), plane_from_normal_distance([0.0, 0.0, 1.0], distance))
    return values


def rms_against_bound(errors: np.ndarray, crb_diag: np.ndarray) -> dict[str, float]:
    """RMS attitude (deg) and position errors over trials, and the RMS bound, from per-trial
    errors ``[d_theta; d_t]`` (n, 6) and Cramer-Rao diagonals (n, 6)."""
    e, c = np.asarray(errors), np.asarray(crb_diag)
    out = {"rot_deg": math.degrees(float(np.sqrt(np.mean(np.sum(e[:, :3] ** 2, axis=1))))),
           "pos": float(np.sqrt(np.mean(np.sum(e[:, 3:] ** 2, axis=1)))),
           "crb_rot_deg": math.degrees(float(np.sqrt(np.mean(c[:, :3].sum(axis=1))))),
           "crb_pos": float(np.sqrt(np.mean(c[:, 3:].sum(axis=1))))}
    out["rot_ratio"] = out["rot_deg"] / out["crb_rot_deg"]
    out["pos_ratio"] = out["pos"] / out["crb_pos"]
    return out


def run_trial(setting: dict[str, float], seed: int) -> dict[str, Any]:
    """One trial of one setting (see the module docstring); JSON-serialisable."""
    from mirror_factors.calibration.pipeline import calibrate

    kwargs = dict(STANDARD, **setting)
    kwargs["n_images"] = int(kwargs["n_images"])
    sc = simulate(np.random.default_rng(seed), **kwargs)
    out: dict[str, Any] = {"seed": seed}
    try:
        res = calibrate(sc.observation_set(), robust="none", seed=seed)
    except DegenerateGeometryError as e:
        out["failed"] = str(e)
        return out
    graph, truth = scenario_graph(sc)
    best = levenberg_marquardt(graph, truth).values
    e_best = graph.error(best)
    mine = gtsam.Values()
    mine.insert(X(0), res.cam_from_base)
    for j, m in enumerate(res.estimate.mirrors):
        mine.insert(M(j), m if m is not None else sc.mirrors[j])
    tol = 1e-6 * max(e_best, 1e-9) + 1e-9
    init_err = pose_error(res.estimate.initial, sc.cam_from_base)
    mle_err = pose_error(res.cam_from_base, sc.cam_from_base)
    crb = cramer_rao(sc)
    out.update({
        "init_err": init_err.tolist(), "mle_err": mle_err.tolist(),
        "crb_diag": np.diag(crb).tolist(),
        "nees": float(mle_err @ np.linalg.solve(res.covariance, mle_err)),
        "iterations": res.timing.iterations,
        "suspect": res.quality.verdict != "good",
        "global_minimum": bool(graph.error(mine) <= e_best + tol),
    })
    naive = levenberg_marquardt(graph, naive_start(sc, seed, kwargs["mirror_distance"]))
    if naive.succeeded:
        out["naive_iterations"] = naive.iterations
        out["naive_global_minimum"] = bool(graph.error(naive.values) <= e_best + tol)
    else:
        out["naive_iterations"] = None
        out["naive_global_minimum"] = False
    return out


def _trial_job(job: tuple[dict[str, float], int]) -> dict[str, Any]:
    return run_trial(*job)


def _seed(sweep_index: int, value_index: int, trial: int) -> int:
    return 1_000_000 * (sweep_index + 1) + 1000 * value_index + trial


def summarize(trials: list[dict[str, Any]]) -> dict[str, float]:
    ok = [t for t in trials if "failed" not in t]
    row: dict[str, float] = {"trials": len(trials), "failed": len(trials) - len(ok)}
    if not ok:
        return row

    def rms(key: str, part: slice) -> float:
        return float(np.sqrt(np.mean([np.sum(np.square(t[key][part])) for t in ok])))

    row["init_rot_deg"] = math.degrees(rms("init_err", slice(0, 3)))
    row["init_pos_cm"] = 100 * rms("init_err", slice(3, 6))
    row["mle_rot_deg"] = math.degrees(rms("mle_err", slice(0, 3)))
    row["mle_pos_cm"] = 100 * rms("mle_err", slice(3, 6))
    row["crb_rot_deg"] = math.degrees(math.sqrt(np.mean([sum(t["crb_diag"][:3]) for t in ok])))
    row["crb_pos_cm"] = 100 * math.sqrt(np.mean([sum(t["crb_diag"][3:]) for t in ok]))
    row["nees"] = float(np.mean([t["nees"] for t in ok]))
    row["iterations"] = float(np.mean([t["iterations"] for t in ok]))
    naive = [t["naive_iterations"] for t in ok if t["naive_iterations"] is not None]
    row["naive_iterations"] = float(np.mean(naive)) if naive else float("nan")
    # Fractions over all trials: a trial the calibration failed on did not converge.
    row["global_minimum"] = sum(t["global_minimum"] for t in ok) / len(trials)
    row["suspect"] = sum(bool(t.get("suspect")) for t in ok)
    row["naive_global_minimum"] = sum(t["naive_global_minimum"] for t in ok) / len(trials)
    return row


def run_study(trials: int = 10, sweeps: Iterable[str] = tuple(SWEEPS),
              workers: int | None = None,
              progress: Callable[[int], Any] | None = None) -> dict[str, Any]:
    """Run the sweeps; ``progress(n)`` is called as trials finish."""
    names = list(sweeps)
    jobs, where = [], []
    for si, name in enumerate(SWEEPS):
        if name not in names:
            continue
        sw = SWEEPS[name]
        for vi, value in enumerate(sw.values):
            for t in range(trials):
                jobs.append(({sw.key: value}, _seed(si, vi, t)))
                where.append((name, vi))
    results: list[dict[str, Any]] = []
    workers = workers or os.cpu_count() or 1
    if workers == 1:
        for job in jobs:
            results.append(_trial_job(job))
            if progress:
                progress(1)
    else:
        with ProcessPoolExecutor(workers) as pool:
            for r in pool.map(_trial_job, jobs, chunksize=1):
                results.append(r)
                if progress:
                    progress(1)
    study: dict[str, Any] = {"trials": trials, "standard": STANDARD, "sweeps": {}}
    for name in names:
        sw = SWEEPS[name]
        rows = []
        for vi, value in enumerate(sw.values):
            chunk = [r for r, w in zip(results, where, strict=True) if w == (name, vi)]
            rows.append({"value": value, **summarize(chunk), "raw": chunk})
        study["sweeps"][name] = {"key": sw.key, "label": sw.label, "rows": rows}
    return study


def markdown_tables(study: dict[str, Any]) -> str:
    lines = [f"Trials per point: {study['trials']}. Errors are RMS over trials; the bound is "
             "the RMS of the per-trial Cramer-Rao bound. NEES: mean normalised error squared "
             "of the MLE with its reported covariance (6 is honest). Iterations: LM from the "
             "analytical / a naive start. Global min.: fraction of trials reaching the lowest "
             "known minimum from the analytical / the naive start. Suspect: trials the "
             "self-check called suspect (the data are clean: false alarms).", ""]
    for sw in study["sweeps"].values():
        lines += [f"### {sw['label']}", "",
                  "| value | analytical deg | analytical cm | MLE deg | MLE cm | CRB deg | "
                  "CRB cm | NEES | iterations | global min. | suspect | failed |",
                  "|---|---|---|---|---|---|---|---|---|---|---|---|"]
        for r in sw["rows"]:
            if "mle_rot_deg" not in r:
                lines.append(f"| {r['value']:g} | - | - | - | - | - | - | - | - | 0% | - | "
                             f"{r['failed']}/{r['trials']} |")
                continue
            lines.append(
                f"| {r['value']:g} | {r['init_rot_deg']:.3f} | {r['init_pos_cm']:.2f} | "
                f"{r['mle_rot_deg']:.3f} | {r['mle_pos_cm']:.2f} | {r['crb_rot_deg']:.3f} | "
                f"{r['crb_pos_cm']:.2f} | {r['nees']:.1f} | {r['iterations']:.1f} / "
                f"{r['naive_iterations']:.1f} | {100 * r['global_minimum']:.0f}% / "
                f"{100 * r['naive_global_minimum']:.0f}% | {r.get('suspect', 0)} | "
                f"{r['failed']}/{r['trials']} |")
        lines.append("")
    return "\n".join(lines)


def plot(study: dict[str, Any], folder: Path) -> list[Path]:
    """One PNG per sweep (matplotlib): attitude and position errors."""
    plt = pyplot()

    paths = []
    for name, sw in study["sweeps"].items():
        rows = [r for r in sw["rows"] if "mle_rot_deg" in r]
        x = [r["value"] for r in rows]
        fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
        for ax, unit, key in ((axes[0], "deg", "rot_deg"), (axes[1], "cm", "pos_cm")):
            ax.plot(x, [r[f"init_{key}"] for r in rows], "o-", label="analytical")
            ax.plot(x, [r[f"mle_{key}"] for r in rows], "s-", label="MLE")
            ax.plot(x, [r[f"crb_{key}"] for r in rows], "k--", label="Cramer-Rao bound")
            ax.set_xlabel(sw["label"])
            ax.set_ylabel(f"RMS {'attitude' if unit == 'deg' else 'position'} error ({unit})")
            ax.set_yscale("log")
            if SWEEPS[name].log_x:
                ax.set_xscale("log")
            ax.grid(True, which="both", alpha=0.3)
            ax.legend()
        fig.suptitle(f"sweep: {sw['label']} ({study['trials']} trials per point)")
        paths.append(save(fig, folder / f"study_{name}.png"))
    return paths


def write_study(study: dict[str, Any], folder: Path) -> list[Path]:
    """``study.json``, ``study.md`` and (when matplotlib is there) the PNG plots."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "study.json").write_text(json.dumps(study, indent=1) + "\n")
    (folder / "study.md").write_text(markdown_tables(study) + "\n")
    written = [folder / "study.json", folder / "study.md"]
    try:
        written += plot(study, folder)
    except ImportError:
        pass
    return written
