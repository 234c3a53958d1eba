#!/usr/bin/env python3
"""GTSAM's Levenberg-Marquardt on the g2o benchmarks, for `mipslam bench pgo --gtsam OUT`.

Usage: pip install gtsam && python3 splat/benches/gtsam_pgo.py ../shared/datasets/g2o OUT

For each of sphere2500.g2o and parking-garage.g2o: reads the file with gtsam.readG2o (3D),
anchors the first pose with a tight prior (as GTSAM's own Pose3SLAMExample_g2o does),
optimises with LevenbergMarquardtParams() defaults (relative and absolute error tolerance 1e-5),
and writes OUT/gtsam_<name>.g2o (the solution) and OUT/gtsam.json (optimiser seconds, reading
excluded; iterations; GTSAM's error = half the chi2 of [t, Log R] under the file's information).
"""
import importlib.metadata
import json
import os
import sys
import time

import gtsam


def main():
    src, out = sys.argv[1], sys.argv[2]
    os.makedirs(out, exist_ok=True)
    report = {"gtsam_version": importlib.metadata.version("gtsam")}
    for name in ["sphere2500.g2o", "parking-garage.g2o"]:
        graph, initial = gtsam.readG2o(os.path.join(src, name), True)
        graph.add(gtsam.PriorFactorPose3(0, initial.atPose3(0), gtsam.noiseModel.Diagonal.Variances([1e-6] * 6)))
        times = []
        for _ in range(3):
            opt = gtsam.LevenbergMarquardtOptimizer(graph, initial, gtsam.LevenbergMarquardtParams())
            t0 = time.perf_counter()
            result = opt.optimize()
            times.append(time.perf_counter() - t0)
        times.sort()
        report[name] = {
            "seconds_median_of_3": times[1],
            "iterations": opt.iterations(),
            "initial_error": graph.error(initial),
            "final_error": graph.error(result),
        }
        gtsam.writeG2o(graph, result, os.path.join(out, "gtsam_" + name))
        print(f"gtsam {name}: {opt.iterations()} iterations, {times[1]:.3f} s, error {graph.error(result):.6f}")
    with open(os.path.join(out, "gtsam.json"), "w") as f:
        json.dump(report, f, indent=1)


if __name__ == "__main__":
    main()
