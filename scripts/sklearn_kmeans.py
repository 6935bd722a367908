#!/usr/bin/env python3
"""scikit-learn's k-means beside ours (crates/et-anchors, `KMeansAlgorithm::Sklearn`).

  fixture OUT.json   Lloyd runs of scikit-learn from given initial centres on seeded points, for
                     the exact-match unit test in crates/et-anchors/src/lloyd.rs (one case has an
                     initial centre far from every point, so that a cluster empties).
  time DIR           scikit-learn's KMeans(20, k-means++, n_init=10, tol 1e-4, lloyd, seed 0) on
                     DIR/moving.npy and DIR/stationary.npy (written by the et-anchors example
                     `kmeans_points`), one thread; prints one JSON line per group.

Needs numpy and scikit-learn (`pip install scikit-learn`); `scripts/kmeans-vs-sklearn` runs both.
"""
import json
import sys
import time

import numpy as np
import sklearn
from sklearn.cluster import KMeans
from threadpoolctl import threadpool_limits


def lloyd_case(points, init, max_iter=300, tol=1e-4):
    km = KMeans(n_clusters=len(init), init=init, n_init=1, max_iter=max_iter, tol=tol, algorithm="lloyd")
    km.fit(points)
    return {
        "init": init.tolist(),
        "max_iter": max_iter,
        "tol": tol,
        "centers": km.cluster_centers_.tolist(),
        "labels": km.labels_.tolist(),
        "inertia": float(km.inertia_),
        "n_iter": int(km.n_iter_),
    }


def fixture(out):
    rng = np.random.RandomState(0)
    means = rng.normal(scale=3.0, size=(5, 6))
    points = means[rng.randint(5, size=400)] + rng.normal(size=(400, 6))
    spread_init = points[rng.choice(400, size=8, replace=False)]
    far_init = spread_init.copy()
    far_init[3] = 100.0
    cases = [lloyd_case(points, spread_init), lloyd_case(points, far_init), lloyd_case(points, spread_init, max_iter=2)]
    with open(out, "w") as f:
        json.dump({"generator": "scripts/sklearn_kmeans.py fixture", "sklearn": sklearn.__version__,
                   "numpy": np.__version__, "points": points.tolist(), "cases": cases}, f)
        f.write("\n")


def timing(directory):
    for group in ("moving", "stationary"):
        points = np.load(f"{directory}/{group}.npy")
        with threadpool_limits(1):
            started = time.perf_counter()
            km = KMeans(n_clusters=20, init="k-means++", n_init=10, max_iter=300, tol=1e-4, algorithm="lloyd",
                        random_state=0).fit(points)
            seconds = time.perf_counter() - started
        print(json.dumps({"group": group, "points": len(points), "algorithm": f"scikit-learn {sklearn.__version__}",
                          "seconds": round(seconds, 4), "inertia": round(float(km.inertia_), 6)}))


if __name__ == "__main__":
    if len(sys.argv) != 3 or sys.argv[1] not in ("fixture", "time"):
        sys.exit(__doc__)
    (fixture if sys.argv[1] == "fixture" else timing)(sys.argv[2])
