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
"""
import argparse
import json
import statistics
import time

import gtsam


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


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("files", nargs="+")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    out = {"gtsam_version": gtsam.__version__ if hasattr(gtsam, "__version__") else "4.3.0", "datasets": {}}
    for path in args.files:
        out["datasets"][path.rsplit("/", 1)[-1]] = run(path, args.repeats)
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
