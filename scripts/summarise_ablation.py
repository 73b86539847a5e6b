#!/usr/bin/env python3
"""The table and learning curves of a Table 3 study over seeds (scripts/study_ablation.sh).

    scripts/summarise_ablation.py OUT [--variants full,forward,...] [--seeds 0,1,2] [--tenth 0.1]

Reads OUT/VARIANT/seed_S/{eval.json, eval_constant.json, eval_log.csv, log.csv} of the finished runs
and writes
  OUT/table.md    mean +- sample std over the seeds (and min..max) of the held-out AbsRel on all /
                  background / object / parked / moving / with-the-camera pixels, the with-camera
                  objects' median log depth ratio (> 0: placed too far), and the ground-truth motion
                  checks of log.csv averaged over the last tenth of the steps (obj_motion_ratio,
                  obj_motion_cos, parked_motion_ratio, ego_motion_cos); the constant depth's row;
                  the count of seeds below the constant; one row per run below;
  OUT/table.json  the same numbers;
  OUT/curves.png  AbsRel (all, object, moving) per evaluation and obj_motion_ratio per 100 steps,
                  mean over the seeds per variant (python3-matplotlib; skipped with a message
                  without it).
Python 3 standard library (matplotlib for the plot only).
"""
import argparse
import csv
import json
import math
import os
import statistics

SUBSETS = [("all", "all"), ("background", "bg"), ("object", "obj"), ("parked", "parked"),
           ("moving", "moving"), ("with_camera", "w/ cam")]
MOTION = ["obj_motion_ratio", "obj_motion_cos", "parked_motion_ratio", "ego_motion_cos"]


def finite_floats(rows, col):
    out = []
    for r in rows:
        v = r.get(col, "")
        if v in ("", "nan"):
            continue
        x = float(v)
        if math.isfinite(x):
            out.append(x)
    return out


def read_run(folder, tenth):
    """The run's final metrics, motion checks and curves, or None when it has no eval.json."""
    path = os.path.join(folder, "eval.json")
    if not os.path.isfile(path):
        return None
    with open(path) as f:
        ev = json.load(f)
    run = {"abs_rel": {k: ev[k]["abs_rel"] for k, _ in SUBSETS if k in ev and ev[k].get("images", 0) > 0},
           "log_ratio_with_camera": ev.get("with_camera", {}).get("log_ratio")}
    constant = os.path.join(folder, "eval_constant.json")
    if os.path.isfile(constant):
        with open(constant) as f:
            c = json.load(f)
        run["constant"] = {k: c[k]["abs_rel"] for k, _ in SUBSETS if k in c and c[k].get("images", 0) > 0}
    with open(os.path.join(folder, "log.csv"), newline="") as f:
        rows = list(csv.DictReader(f))
    run["steps"] = len(rows)
    last = rows[len(rows) - max(1, int(round(tenth * len(rows)))):]
    run["motion"] = {}
    for c in MOTION:
        v = finite_floats(last, c)
        run["motion"][c] = sum(v) / len(v) if v else None
    run["ratio_curve"] = []
    for lo in range(0, len(rows), 100):
        v = finite_floats(rows[lo:lo + 100], "obj_motion_ratio")
        run["ratio_curve"].append((lo + 50, sum(v) / len(v) if v else float("nan")))
    run["eval_curve"] = []
    eval_log = os.path.join(folder, "eval_log.csv")
    if os.path.isfile(eval_log):
        with open(eval_log, newline="") as f:
            for r in csv.DictReader(f):
                run["eval_curve"].append({"step": int(r["step"]), "all": float(r["abs_rel_all"]),
                                          "object": float(r["abs_rel_object"]),
                                          "moving": float(r["abs_rel_moving"]) if r.get("abs_rel_moving") else float("nan")})
    return run


def spread(values):
    v = [x for x in values if x is not None and math.isfinite(x)]
    if not v:
        return None
    return {"mean": statistics.fmean(v), "std": statistics.stdev(v) if len(v) > 1 else 0.0,
            "min": min(v), "max": max(v), "n": len(v)}


def cell(s, digits=3):
    if s is None:
        return "-"
    if s["n"] == 1:
        return f"{s['mean']:.{digits}f}"
    return f"{s['mean']:.{digits}f} +- {s['std']:.{digits}f}"


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out")
    ap.add_argument("--variants", default="baseline,baseline+gc,inverse,inverse+gc,forward,full")
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--tenth", type=float, default=0.1, help="fraction of the last steps for the motion checks")
    a = ap.parse_args()
    variants = a.variants.split(",")
    seeds = a.seeds.split(",")
    runs = {v: {s: read_run(os.path.join(a.out, v, f"seed_{s}"), a.tenth) for s in seeds} for v in variants}
    constant = next((r["constant"] for v in variants for r in runs[v].values() if r and "constant" in r), None)

    summary = {"variants": {}, "constant": constant, "seeds": seeds}
    lines = [f"Study in `{a.out}`: mean +- sample std over the finished seeds (n), AbsRel on the held-out frames; "
             f"motion checks over the last {a.tenth:g} of the steps.", "",
             "| variant | n | " + " | ".join(n for _, n in SUBSETS) + " | w/ cam log ratio | obj ratio | obj cos | parked ratio | "
             "moving < constant | all < constant |",
             "| --- | --- |" + " --- |" * (len(SUBSETS) + 6)]
    for v in variants:
        done = {s: r for s, r in runs[v].items() if r}
        cols = {k: spread([r["abs_rel"].get(k) for r in done.values()]) for k, _ in SUBSETS}
        lr = spread([r["log_ratio_with_camera"] for r in done.values()])
        mot = {c: spread([r["motion"][c] for r in done.values()]) for c in MOTION}
        below = {}
        for k in ("moving", "all"):
            if constant and k in constant:
                below[k] = f"{sum(r['abs_rel'].get(k, math.inf) < constant[k] for r in done.values())}/{len(done)}"
        summary["variants"][v] = {"n": len(done), "abs_rel": cols, "log_ratio_with_camera": lr, "motion": mot,
                                  "below_constant": below, "runs": {s: {k: r[k] for k in ("abs_rel", "log_ratio_with_camera", "motion", "steps")}
                                                                     for s, r in done.items()}}
        lines.append(f"| {v} | {len(done)} | " + " | ".join(cell(cols[k]) for k, _ in SUBSETS) + f" | {cell(lr)} | "
                     f"{cell(mot['obj_motion_ratio'])} | {cell(mot['obj_motion_cos'])} | {cell(mot['parked_motion_ratio'])} | "
                     f"{below.get('moving', '-')} | {below.get('all', '-')} |")
    if constant:
        lines.append("| (constant) | | " + " | ".join(f"{constant[k]:.3f}" if k in constant else "-" for k, _ in SUBSETS) +
                     " | | | | | | |")
    lines += ["", "Per run (AbsRel all / object / moving / w/ cam, w/ cam log ratio, obj_motion_ratio, obj_motion_cos):", "",
              "| variant | seed | steps | all | obj | moving | w/ cam | log ratio | obj ratio | obj cos |",
              "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    fmt = lambda x: "-" if x is None else f"{x:.3f}"  # noqa: E731
    for v in variants:
        for s, r in runs[v].items():
            if not r:
                lines.append(f"| {v} | {s} | not finished | | | | | | | |")
                continue
            ar = r["abs_rel"]
            lines.append(f"| {v} | {s} | {r['steps']} | {fmt(ar.get('all'))} | {fmt(ar.get('object'))} | {fmt(ar.get('moving'))} | "
                         f"{fmt(ar.get('with_camera'))} | {fmt(r['log_ratio_with_camera'])} | "
                         f"{fmt(r['motion']['obj_motion_ratio'])} | {fmt(r['motion']['obj_motion_cos'])} |")
    table = "\n".join(lines) + "\n"
    with open(os.path.join(a.out, "table.md"), "w") as f:
        f.write(table)
    with open(os.path.join(a.out, "table.json"), "w") as f:
        json.dump(summary, f, indent=1)
    print(table, end="")
    plot(a.out, variants, runs, constant)


def plot(out, variants, runs, constant):
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("curves.png skipped: no matplotlib for this interpreter (Debian: apt install python3-matplotlib)")
        return
    fig, axes = plt.subplots(1, 4, figsize=(18, 4))
    panels = [("all", "AbsRel, all pixels"), ("object", "AbsRel, object pixels"), ("moving", "AbsRel, moving objects")]
    for v in variants:
        done = [r for r in runs[v].values() if r]
        if not done:
            continue
        for ax, (key, title) in zip(axes[:3], panels):
            curves = [r["eval_curve"] for r in done if r["eval_curve"]]
            if not curves:
                continue
            n = min(len(c) for c in curves)
            steps = [curves[0][i]["step"] for i in range(n)]
            mean = [statistics.fmean(c[i][key] for c in curves) for i in range(n)]
            line, = ax.plot(steps, mean, label=f"{v} ({len(curves)})")
            for c in curves:
                ax.plot([p["step"] for p in c], [p[key] for p in c], color=line.get_color(), alpha=0.25, lw=0.8)
            ax.set_title(title)
        n = min(len(r["ratio_curve"]) for r in done)
        x = [done[0]["ratio_curve"][i][0] for i in range(n)]
        y = [statistics.fmean(r["ratio_curve"][i][1] for r in done) for i in range(n)]
        axes[3].plot(x, y, label=v)
        axes[3].set_title("obj_motion_ratio per 100 steps")
    for ax, (key, _) in zip(axes[:3], panels):
        if constant and key in constant:
            ax.axhline(constant[key], color="k", ls="--", lw=0.8, label="constant depth")
    for ax in axes:
        ax.set_xlabel("step")
        ax.grid(alpha=0.3)
    axes[3].axhline(1.0, color="k", lw=0.6)
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(os.path.join(out, "curves.png"), dpi=90)
    print(f"written: {os.path.join(out, 'curves.png')}")


if __name__ == "__main__":
    main()
