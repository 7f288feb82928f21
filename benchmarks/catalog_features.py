"""Counts trackable corner features on every movable link of every catalog object.

Each object is rendered alone on a plain table at the default camera (640x480,
45 degree vertical field of view); ``cv2.goodFeaturesToTrack`` (at most 1000
features, quality level 0.01, minimum distance 5 px) runs on the grey image, and
the label image assigns each feature to a body. The goal is at least 100
features on every movable link. Prints a table (and saves it with --csv);
never fails on the numbers. The last column of each object's summary line is
the number of features in the whole image: at 1000 the detector's cap binds,
so long chains cannot give every link 100.
"""

from __future__ import annotations

import argparse
import csv
import time

import cv2
import numpy as np

from diagrams.objects import get_object, object_names
from diagrams.objects.preview import render_object

GOAL = 100


def count_features(rgb: np.ndarray, label: np.ndarray) -> dict[int, int]:
    """Features per label value.

    Args:
        rgb: (H, W, 3) uint8 image.
        label: (H, W) label image.

    Returns:
        label value -> number of ``goodFeaturesToTrack`` corners on it.
    """
    gray = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2GRAY)
    corners = cv2.goodFeaturesToTrack(gray, maxCorners=1000, qualityLevel=0.01, minDistance=5)
    counts: dict[int, int] = {}
    if corners is None:
        return counts
    h, w = label.shape
    for u, v in corners.reshape(-1, 2):
        value = int(label[min(int(round(v)), h - 1), min(int(round(u)), w - 1)])
        counts[value] = counts.get(value, 0) + 1
    return counts


def main(argv: list[str] | None = None) -> None:
    """Command-line entry: prints the features-per-movable-link table."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("names", nargs="*", help="objects to measure (default: all)")
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--height", type=int, default=480)
    parser.add_argument("--save", default="", help="folder to save the rendered RGB images to")
    parser.add_argument("--csv", default="", help="file to save the table to (CSV)")
    args = parser.parse_args(argv)
    names = args.names or object_names()
    print(f"{'object':<18} {'link':<26} {'features':>8} {'pixels':>7}  goal>={GOAL}")
    below = []
    rows = []
    for name in names:
        start = time.perf_counter()
        view = render_object(get_object(name), width=args.width, height=args.height)
        counts = count_features(view.rgb, view.label)
        if args.save:
            cv2.imwrite(f"{args.save}/{name}.png", cv2.cvtColor(view.rgb, cv2.COLOR_RGB2BGR))
        for body in view.ground_truth.movable_bodies():
            n = counts.get(body.body_index, 0)
            pixels = int(np.count_nonzero(view.label == body.body_index))
            ok = "ok" if n >= GOAL else "LOW"
            if n < GOAL:
                below.append(f"{name}/{body.name}")
            print(f"{name:<18} {body.name:<26} {n:>8d} {pixels:>7d}  {ok}")
            rows.append((name, body.name, n, pixels, sum(counts.values())))
        print(
            f"{'':<18} ({time.perf_counter() - start:.1f} s, all features: {sum(counts.values())})"
        )
    print(f"links below {GOAL}: {len(below)} {below}")
    if args.csv:
        with open(args.csv, "w", newline="") as f:
            writer = csv.writer(f)
            writer.writerow(["object", "link", "features", "pixels", "features_in_image"])
            writer.writerows(rows)


if __name__ == "__main__":
    main()
