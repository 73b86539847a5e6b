"""The study scripts on run folders written here: scripts/summarise_ablation.py (mean, sample std,
the counts against the constant depth, the motion checks over the last tenth) and
scripts/log_windows.py (window means that leave NaN out, labelled by the logged steps)."""
import csv
import json
import os
import subprocess
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
SUBSETS = ["all", "background", "object", "parked", "moving", "with_camera"]
LOG_COLUMNS = ["step", "obj_motion_ratio", "obj_motion_cos", "parked_motion_ratio", "ego_motion_cos"]


def write_run(folder, abs_rel, log_ratio, ratios, first_step=0):
    os.makedirs(folder)
    ev = {k: {"abs_rel": v, "log_ratio": log_ratio if k == "with_camera" else 0.0, "images": 2}
          for k, v in zip(SUBSETS, abs_rel)}
    with open(os.path.join(folder, "eval.json"), "w") as f:
        json.dump(ev, f)
    constant = {k: {"abs_rel": 0.5, "images": 2} for k in SUBSETS}
    with open(os.path.join(folder, "eval_constant.json"), "w") as f:
        json.dump(constant, f)
    with open(os.path.join(folder, "log.csv"), "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(LOG_COLUMNS)
        for i, r in enumerate(ratios):
            w.writerow([first_step + i, r, "nan" if i % 2 else 0.8, 0.25, 0.99])


def run_script(name, *args):
    return subprocess.run([sys.executable, os.path.join(ROOT, "scripts", name), *args], check=True,
                          capture_output=True, text=True).stdout


def test_summarise_ablation(tmp_path):
    out = str(tmp_path)
    # 20 steps: the last tenth is steps 18 and 19 (ratios 0.9, 1.1 -> 1.0; cosine only at 18: 0.8)
    write_run(os.path.join(out, "full", "seed_0"), [0.2, 0.1, 0.4, 0.3, 0.25, 0.7], 0.4, [0.5] * 18 + [0.9, 1.1])
    write_run(os.path.join(out, "full", "seed_1"), [0.4, 0.3, 0.6, 0.3, 0.55, 0.9], 0.6, [0.5] * 18 + [0.7, 0.9])
    run_script("summarise_ablation.py", out, "--variants", "full", "--seeds", "0,1")
    table = json.load(open(os.path.join(out, "table.json")))
    full = table["variants"]["full"]
    assert full["abs_rel"]["all"]["mean"] == pytest.approx(0.3)
    assert full["abs_rel"]["all"]["std"] == pytest.approx(2 ** 0.5 * 0.1)  # sample std of 0.2, 0.4
    assert full["motion"]["obj_motion_ratio"]["mean"] == pytest.approx((1.0 + 0.8) / 2)
    assert full["motion"]["obj_motion_cos"]["mean"] == pytest.approx(0.8)
    text = open(os.path.join(out, "table.md")).read()
    header, separator = [l for l in text.splitlines() if l.startswith("| ")][:2]
    assert header.count("|") == separator.count("|")
    row = next(l for l in text.splitlines() if l.startswith("| full | 2 |"))
    assert "0.300 +- 0.141" in row
    assert row.rstrip().endswith("| 1/2 | 2/2 |")  # moving below the constant's 0.5: one seed; all: both


def test_log_windows(tmp_path):
    folder = os.path.join(str(tmp_path), "run")
    write_run(folder, [0.2] * 6, 0.0, [1.0, 2.0, 3.0, 5.0], first_step=1200)
    text = run_script("log_windows.py", os.path.join(folder, "log.csv"), "--window", "2",
                      "--columns", "obj_motion_ratio,obj_motion_cos")
    assert "| 1200-1201 | 1.5000 | 0.8000 |" in text  # the NaN cosine of step 1201 is left out
    assert "| 1202-1203 | 4.0000 | 0.8000 |" in text
