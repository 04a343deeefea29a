"""Computes the tracking figures of `swarm eval --mot-frames FILE` with py-motmetrics (an
independent implementation of CLEAR MOT and IDF1) and prints them as JSON, for tests/tracking.rs
to compare with the project's own.

Usage: python3 mot_check.py FRAMES.csv MATCH_DISTANCE_M
"""

import csv
import json
import math
import sys
from collections import defaultdict

import motmetrics as mm
import numpy as np


def main():
    path, within = sys.argv[1], float(sys.argv[2])
    frames = defaultdict(lambda: ([], []))
    with open(path, newline="") as f:
        for row in csv.DictReader(f):
            objects, hypotheses = frames[int(row["frame"])]
            (objects if row["kind"] == "o" else hypotheses).append((int(row["id"]), float(row["x"]), float(row["y"])))
    acc = mm.MOTAccumulator(auto_id=False)
    for frame in sorted(frames):
        objects, hypotheses = frames[frame]
        d = np.full((len(objects), len(hypotheses)), np.nan)
        for i, (_, ox, oy) in enumerate(objects):
            for j, (_, hx, hy) in enumerate(hypotheses):
                distance = math.hypot(ox - hx, oy - hy)
                if distance <= within:
                    d[i, j] = distance
        acc.update([o[0] for o in objects], [h[0] for h in hypotheses], d, frameid=frame)
    names = ["num_objects", "num_predictions", "num_misses", "num_false_positives", "num_switches",
             "num_fragmentations", "mota", "motp", "idf1", "num_matches"]
    summary = mm.metrics.create().compute(acc, metrics=names, name="swarm")
    print(json.dumps({n: float(summary[n].iloc[0]) for n in names}))


if __name__ == "__main__":
    main()
