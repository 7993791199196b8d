#!/usr/bin/env python3
"""`sightline solve --incremental` beside GTSAM's iSAM2, one file per process for both.

    /tmp/gtsam-venv/bin/python benches/isam2_side_by_side.py --runs 15 \\
        tests/data/w100.graph tests/data/known_landmark_localization_20.g2o \\
        -- --decrease-tolerance 1e-4 --relinearize-threshold 0.1

Each run starts a fresh `sightline solve FILE --incremental --prior-sigma 0.01 --json [flags]`
and a fresh `benches/gtsam_compare.py --isam2 --repeats 1 FILE` (so both first updates are
cold: a process that has already run iSAM2 on another file starts the next one warm), the two
in alternating order from run to run so slow spells of the machine fall on both. It prints, per
file, the median over runs of each run's median, p99 and largest update, the chi2 each ends
at, and ours against GTSAM's batch optimum ((ours − batch) / batch, the largest over runs). Run
it with the interpreter of a venv holding `gtsam==4.3.0` and `numpy` (see gtsam_compare.py).
"""

import argparse
import json
import os
import statistics
import subprocess
import sys

HERE = os.path.dirname(os.path.abspath(__file__))


def run_sightline(binary, path, flags):
    out = subprocess.run(
        [binary, "solve", path, "--incremental", "--prior-sigma", "0.01", "--json", *flags],
        check=True,
        capture_output=True,
        text=True,
    ).stdout
    d = json.loads(out)
    return d["step_ms_median"], d["step_ms_p99"], d["chi2_final"], d["step_ms_max"]


def run_isam2(path):
    out = subprocess.run(
        [sys.executable, os.path.join(HERE, "gtsam_compare.py"), "--isam2", "--repeats", "1", path],
        check=True,
        capture_output=True,
        text=True,
    ).stdout
    d = next(iter(json.loads(out)["datasets"].values()))
    return (
        d["isam2_step_ms_median"],
        d["isam2_step_ms_p99"],
        d["isam2_chi2_final"],
        d["chi2_final"],
        d["isam2_step_ms_max"],
    )


def main():
    argv = sys.argv[1:]
    flags = []
    if "--" in argv:
        i = argv.index("--")
        argv, flags = argv[:i], argv[i + 1 :]
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", type=int, default=15)
    ap.add_argument(
        "--sightline",
        default=os.path.join(HERE, "..", "target", "release", "sightline"),
        help="the sightline binary (default: target/release/sightline)",
    )
    ap.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    ap.add_argument("files", nargs="+")
    args = ap.parse_args(argv)

    results = {f: {"ours": [], "isam2": []} for f in args.files}
    for r in range(args.runs):
        for f in args.files:
            order = [("ours", lambda: run_sightline(args.sightline, f, flags)), ("isam2", lambda: run_isam2(f))]
            if r % 2:
                order.reverse()
            for name, fn in order:
                results[f][name].append(fn())

    summary = {"runs": args.runs, "sightline_flags": flags, "datasets": {}}
    for f, res in results.items():
        ours, isam = res["ours"], res["isam2"]
        summary["datasets"][os.path.basename(f)] = {
            "ours_median_ms": statistics.median(x[0] for x in ours),
            "ours_p99_ms": statistics.median(x[1] for x in ours),
            "ours_max_ms": statistics.median(x[3] for x in ours),
            "ours_chi2_final": [min(x[2] for x in ours), max(x[2] for x in ours)],
            "isam2_median_ms": statistics.median(x[0] for x in isam),
            "isam2_p99_ms": statistics.median(x[1] for x in isam),
            "isam2_max_ms": statistics.median(x[4] for x in isam),
            "isam2_chi2_final": statistics.median(x[2] for x in isam),
            "gtsam_batch_chi2_final": isam[0][3],
        }
    if args.json:
        print(json.dumps(summary, indent=1))
        return
    print(f"{args.runs} runs, sightline flags: {' '.join(flags) or '(none)'}")
    print("| file | iSAM2 p99 / max (ms) | iSAM2 chi2 | sightline p99 / max (ms) | sightline chi2 | GTSAM batch chi2 | our chi2 gap |")
    print("|---|---|---|---|---|---|---|")
    for name, d in summary["datasets"].items():
        lo, hi = d["ours_chi2_final"]
        batch = d["gtsam_batch_chi2_final"]
        chi2 = f"{lo:.10g}" if lo == hi else f"{lo:.10g}–{hi:.10g}"
        gap = (hi - batch) / batch if batch > 0 else hi - batch
        print(
            f"| {name} | {d['isam2_p99_ms']:.3f} / {d['isam2_max_ms']:.3f} | {d['isam2_chi2_final']:.10g} "
            f"| {d['ours_p99_ms']:.3f} / {d['ours_max_ms']:.3f} | {chi2} | {batch:.10g} | {gap:.1e} |"
        )


if __name__ == "__main__":
    main()
