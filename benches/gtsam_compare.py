#!/usr/bin/env python3
"""Times GTSAM's batch LM on the same datasets and set-up as `sightline bench smoother`, for a
same-machine ratio.

    python3 -m venv /tmp/gtsam-venv && /tmp/gtsam-venv/bin/pip install gtsam==4.3.0 numpy
    /tmp/gtsam-venv/bin/python benches/gtsam_compare.py tests/data/M3500.g2o ../shared/data/w10000.graph

Set-up (as tests/data/reference/README.md): readG2o for .g2o files (is3D when the file has SE3
records), load2D otherwise; a prior on the first pose at its initial value, sigma 0.01 on every
tangent component; LM from the file's initial values, at most 100 iterations, relative and
absolute error tolerances 1e-10; then the final pose's marginal. Prints one JSON object with the
median of --repeats runs.

With --isam2 it also feeds each file to iSAM2 with its defaults, pose by pose as
REFERENCE.md describes (step i adds pose i, its initial value from the file, and every factor
whose largest pose index is i, landmarks with the first step that sees them; the prior joins
step 0), and reports the median, p99 (numpy's interpolation, as `sightline solve --incremental
--json`) and max of `update()`, median over repeats per step, with the chi2 iSAM2 ends at. It
runs before the batch solve, so with --repeats 1 the first file's first update is cold, as in
one run of `sightline solve`; later files in the same process find iSAM2 warm. For a cold
comparison file by file, `benches/isam2_side_by_side.py` runs one file per process for both.
"""
import argparse
import json
import statistics
import time

import gtsam
import numpy as np


def load(path):
    if path.endswith(".g2o"):
        with open(path) as f:
            is3d = "SE3" in f.read()
        graph, values = gtsam.readG2o(path, is3d)
    else:
        is3d = False
        graph, values = gtsam.load2D(path)
    return graph, values, is3d


def run(path, repeats):
    graph, values, is3d = load(path)
    poses = sorted(k for k in values.keys() if gtsam.Symbol(k).chr() != ord("l"))
    first, last = poses[0], poses[-1]
    noise = gtsam.noiseModel.Isotropic.Sigma(6 if is3d else 3, 0.01)
    if is3d:
        graph.add(gtsam.PriorFactorPose3(first, values.atPose3(first), noise))
    else:
        graph.add(gtsam.PriorFactorPose2(first, values.atPose2(first), noise))
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(100)
    params.setRelativeErrorTol(1e-10)
    params.setAbsoluteErrorTol(1e-10)
    solve_s, marginal_s = [], []
    for _ in range(repeats):
        t0 = time.perf_counter()
        optimizer = gtsam.LevenbergMarquardtOptimizer(graph, values, params)
        result = optimizer.optimize()
        solve_s.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        gtsam.Marginals(graph, result).marginalCovariance(last)
        marginal_s.append(time.perf_counter() - t0)
    solve = statistics.median(solve_s)
    return {
        "solve_s": solve,
        "per_iteration_s": solve / max(1, optimizer.iterations()),
        "marginal_s": statistics.median(marginal_s),
        "chi2_final": 2 * graph.error(result),
        "iterations": optimizer.iterations(),
    }


def isam2_steps(graph, values):
    """Per step: (new values, new factors), as REFERENCE.md groups them."""
    def is_pose(k):
        return gtsam.Symbol(k).chr() != ord("l")

    poses = sorted(k for k in values.keys() if is_pose(k))
    index = {k: i for i, k in enumerate(poses)}
    by_step = [[] for _ in poses]
    for f in range(graph.size()):
        factor = graph.at(f)
        if factor is None:
            continue
        step = max(index[k] for k in factor.keys() if is_pose(k))
        by_step[step].append(factor)
    seen = set()
    steps = []
    for i, factors in enumerate(by_step):
        new = gtsam.Values()
        for k in [poses[i]] + [k for f in factors for k in f.keys() if not is_pose(k)]:
            if k not in seen:
                seen.add(k)
                new.insert(k, values.atPose3(k) if values.exists(k) and is_pose(k) and IS3D[0]
                           else values.atPose2(k) if is_pose(k)
                           else values.atPoint3(k) if IS3D[0] else values.atPoint2(k))
        g = gtsam.NonlinearFactorGraph()
        for f in factors:
            g.add(f)
        steps.append((new, g))
    return steps


IS3D = [False]


def run_isam2(path, repeats):
    graph, values, is3d = load(path)
    IS3D[0] = is3d
    poses = sorted(k for k in values.keys() if gtsam.Symbol(k).chr() != ord("l"))
    noise = gtsam.noiseModel.Isotropic.Sigma(6 if is3d else 3, 0.01)
    first = poses[0]
    prior = (gtsam.PriorFactorPose3(first, values.atPose3(first), noise) if is3d
             else gtsam.PriorFactorPose2(first, values.atPose2(first), noise))
    steps = isam2_steps(graph, values)
    steps[0][1].add(prior)
    graph.add(prior)
    times = []
    for _ in range(repeats):
        isam = gtsam.ISAM2(gtsam.ISAM2Params())
        t = []
        for new, g in steps:
            t0 = time.perf_counter()
            isam.update(g, new)
            t.append(time.perf_counter() - t0)
        times.append(t)
    ms = np.median(np.array(times), axis=0) * 1e3
    return {
        "isam2_step_ms_median": float(np.percentile(ms, 50)),
        "isam2_step_ms_p99": float(np.percentile(ms, 99)),
        "isam2_step_ms_max": float(ms.max()),
        "isam2_chi2_final": 2 * graph.error(isam.calculateEstimate()),
    }


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("files", nargs="+")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--isam2", action="store_true", help="also time iSAM2 step by step")
    args = ap.parse_args()
    out = {"gtsam_version": gtsam.__version__ if hasattr(gtsam, "__version__") else "4.3.0", "datasets": {}}
    for path in args.files:
        # iSAM2 first, so (for the first file) its first update is as cold as
        # `sightline solve --incremental`'s.
        row = run_isam2(path, args.repeats) if args.isam2 else {}
        row.update(run(path, args.repeats))
        out["datasets"][path.rsplit("/", 1)[-1]] = row
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
