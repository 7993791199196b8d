#!/usr/bin/env python3
"""Writes a seeded pose graph with loop closures as a g2o file, for trying the smoother's
defaults on graphs they were not tuned on.

    /tmp/gtsam-venv/bin/python benches/pose_graph.py --dim 3 --poses 3000 --seed 11 /tmp/g3.g2o
    /tmp/gtsam-venv/bin/python benches/pose_graph.py --dim 2 --poses 5000 --seed 5 /tmp/g2.g2o

A Manhattan-world walk (as M3500 and sphere2500 are): one unit forward per pose, turning by a
right angle with probability --turn (in 3-D also up or down), kept inside a box of side --box so
the path crosses itself. Pose i closes a loop to each earlier pose (at least 20 back) that lies
within 0.5 units of it, with probability --closure each. Odometry and closures are the true
relative pose with Gaussian noise (sigma --sigma-t per translation axis, --sigma-r per rotation
axis); vertices hold the composed noisy odometry, as those files do. Needs gtsam and numpy (the
venv of gtsam_compare.py).
"""

import argparse
import random

import gtsam
import numpy as np


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dim", type=int, choices=[2, 3], default=3)
    ap.add_argument("--poses", type=int, default=3000)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--box", type=float, default=None, help="side of the box (default: poses^(1/dim) * 1.2)")
    ap.add_argument("--turn", type=float, default=0.3)
    ap.add_argument("--closure", type=float, default=0.5)
    ap.add_argument("--sigma-t", type=float, default=0.05)
    ap.add_argument("--sigma-r", type=float, default=0.01)
    ap.add_argument("out")
    args = ap.parse_args()
    rng = random.Random(args.seed)
    box = args.box or 1.2 * args.poses ** (1.0 / args.dim)

    # True poses on the grid.
    dirs = [(1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0)] + ([(0, 0, 1), (0, 0, -1)] if args.dim == 3 else [])
    pos = np.zeros(3)
    d = 0
    truth = []
    for i in range(args.poses):
        if i > 0:
            if rng.random() < args.turn:
                d = rng.randrange(len(dirs))
            nxt = pos + np.array(dirs[d], dtype=float)
            while np.any(np.abs(nxt) > box / 2):
                d = rng.randrange(len(dirs))
                nxt = pos + np.array(dirs[d], dtype=float)
            pos = nxt
        yaw = {0: 0.0, 1: np.pi, 2: np.pi / 2, 3: -np.pi / 2}.get(d, 0.0)
        pitch = {4: -np.pi / 2, 5: np.pi / 2}.get(d, 0.0)
        if args.dim == 3:
            truth.append(gtsam.Pose3(gtsam.Rot3.Ypr(yaw, pitch, 0.0), gtsam.Point3(*pos)))
        else:
            truth.append(gtsam.Pose2(pos[0], pos[1], yaw))

    def noisy(rel):
        if args.dim == 3:
            xi = np.concatenate(
                [np.array([rng.gauss(0, args.sigma_r) for _ in range(3)]), np.array([rng.gauss(0, args.sigma_t) for _ in range(3)])]
            )
            return rel.compose(gtsam.Pose3.Expmap(xi))
        xi = np.array([rng.gauss(0, args.sigma_t), rng.gauss(0, args.sigma_t), rng.gauss(0, args.sigma_r)])
        return rel.compose(gtsam.Pose2.Expmap(xi))

    edges = []
    cells = {}
    for i in range(args.poses):
        if i > 0:
            edges.append((i - 1, i, noisy(truth[i - 1].between(truth[i]))))
        p = truth[i].translation()
        key = tuple(int(round(c)) for c in (p if args.dim == 3 else (p[0], p[1], 0.0)))
        for j in cells.get(key, []):
            if i - j >= 20 and rng.random() < args.closure:
                edges.append((j, i, noisy(truth[j].between(truth[i]))))
        cells.setdefault(key, []).append(i)

    # Initial values: the noisy odometry composed.
    init = [truth[0]]
    for a, b, z in edges:
        if b == a + 1:
            init.append(init[a].compose(z))

    it, ir = 1.0 / args.sigma_t**2, 1.0 / args.sigma_r**2
    with open(args.out, "w") as f:
        for i, p in enumerate(init):
            if args.dim == 3:
                q = p.rotation().toQuaternion()
                t = p.translation()
                f.write(f"VERTEX_SE3:QUAT {i} {t[0]:.9g} {t[1]:.9g} {t[2]:.9g} {q.x():.9g} {q.y():.9g} {q.z():.9g} {q.w():.9g}\n")
            else:
                f.write(f"VERTEX_SE2 {i} {p.x():.9g} {p.y():.9g} {p.theta():.9g}\n")
        for a, b, z in edges:
            if args.dim == 3:
                q = z.rotation().toQuaternion()
                t = z.translation()
                # g2o's information is over [t, r], upper triangle row by row.
                info = np.diag([it, it, it, ir, ir, ir])
                tri = " ".join(f"{info[r, c]:.9g}" for r in range(6) for c in range(r, 6))
                f.write(
                    f"EDGE_SE3:QUAT {a} {b} {t[0]:.9g} {t[1]:.9g} {t[2]:.9g} {q.x():.9g} {q.y():.9g} {q.z():.9g} {q.w():.9g} {tri}\n"
                )
            else:
                f.write(f"EDGE_SE2 {a} {b} {z.x():.9g} {z.y():.9g} {z.theta():.9g} {it:.9g} 0 0 {it:.9g} 0 {ir:.9g}\n")
    closures = sum(1 for a, b, _ in edges if b != a + 1)
    print(f"{args.out}: {args.poses} poses, {len(edges)} edges, {closures} loop closures")


if __name__ == "__main__":
    main()
