#!/usr/bin/env python3
"""Means of a training run's log.csv columns over windows of steps (default 100).

    scripts/log_windows.py out/train/log.csv [more log.csv ...] [--window 100] [--columns a,b,...]

The ground-truth motion checks (apps/train/README.md) are the default columns. Python 3 standard
library only; NaN entries (a batch without the object kind) are left out of a window's mean.
"""
import argparse
import csv
import math

DEFAULT = "ego_motion_cos,ego_motion_scale,obj_motion_cos,obj_motion_ratio,parked_motion_ratio,L_t,L_h,height_prior"


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("logs", nargs="+")
    ap.add_argument("--window", type=int, default=100)
    ap.add_argument("--columns", default=DEFAULT)
    a = ap.parse_args()
    cols = a.columns.split(",")
    for path in a.logs:
        with open(path, newline="") as f:
            rows = list(csv.DictReader(f))
        missing = [c for c in cols if rows and c not in rows[0]]
        if missing:
            raise SystemExit(f"{path}: no column {', '.join(missing)}")
        print(f"{path}: {len(rows)} steps")
        print("| steps | " + " | ".join(cols) + " |")
        print("| --- |" + " --- |" * len(cols))
        for lo in range(0, len(rows), a.window):
            seg = rows[lo:lo + a.window]

            def mean(c):
                v = [float(r[c]) for r in seg if r[c] not in ("", "nan") and not math.isnan(float(r[c]))]
                return f"{sum(v) / len(v):.4f}" if v else "-"

            print(f"| {seg[0]['step']}-{seg[-1]['step']} | " + " | ".join(mean(c) for c in cols) + " |")


if __name__ == "__main__":
    main()
