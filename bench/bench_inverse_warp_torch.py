#!/usr/bin/python3
"""PyTorch counterpart of bench_inverse_warp.cpp: a straightforward CPU implementation of the
inverse warp (paper eq. 2, the reference code's inverse_warp: back-project, transform, project,
grid_sample with align_corners=True and zeros padding), forward and forward + backward (autograd),
float32, B = 4, C = 3, at 256x832 and 128x416, on 1 and 2 threads.

Run it with Debian's interpreter, which has python3-torch (the `python3` first on PATH may be
another one without torch):

    /usr/bin/python3 bench/bench_inverse_warp_torch.py [--ours ours.json] [--time 3] [--sizes 256x832,128x416]

Inputs are made once per size and reused; the identity pixel grid is cached like the reference's
`pixel_coords`. Each call's outputs and autograd intermediates are allocated by torch's CPU
allocator (glibc malloc). glibc returns large blocks to the kernel on free by default, and fresh
pages cost ~15 us per 4 KiB here (docs/experiments.md), so unless --no-malloc-tuning is given the script
re-executes itself with MALLOC_MMAP_THRESHOLD_ / MALLOC_TRIM_THRESHOLD_ set so that freed blocks
are kept and reused ("reused memory", the same footing as the C++ benchmark).

Timing: each configuration is warmed up, then called repeatedly for about --time seconds; every
call is timed on its own and the median (and min) is reported, in ms.
With --ours FILE (the JSON of `bench_inverse_warp --benchmark_out=FILE --benchmark_out_format=json`)
it also prints torch_median / ours_median for every configuration: how many times faster ours is.
"""
import argparse
import json
import os
import statistics
import sys
import time

MALLOC_ENV = {"MALLOC_MMAP_THRESHOLD_": str(32 * 1024 * 1024), "MALLOC_TRIM_THRESHOLD_": str(1 << 40)}


def parse_args():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--sizes", default="256x832,128x416", help="comma-separated HxW list")
    p.add_argument("--threads", default="1,2", help="comma-separated thread counts")
    p.add_argument("--batch", type=int, default=4)
    p.add_argument("--time", type=float, default=3.0, help="seconds of timed calls per configuration")
    p.add_argument("--min-calls", type=int, default=7)
    p.add_argument("--ours", help="Google Benchmark JSON of bench_inverse_warp, to print ratios")
    p.add_argument("--no-malloc-tuning", action="store_true",
                   help="leave glibc malloc at its defaults (freed large blocks go back to the kernel)")
    return p.parse_args()


args = parse_args()
if not args.no_malloc_tuning and any(os.environ.get(k) != v for k, v in MALLOC_ENV.items()):
    os.environ.update(MALLOC_ENV)
    os.execv(sys.executable, [sys.executable] + sys.argv)

import torch  # noqa: E402  (after the re-exec, so that malloc sees its settings from the start)
import torch.nn.functional as F  # noqa: E402


def euler2mat(angle):
    """R = Rx(rx) Ry(ry) Rz(rz), (B, 3) -> (B, 3, 3), as the reference's euler2mat."""
    B = angle.size(0)
    x, y, z = angle[:, 0], angle[:, 1], angle[:, 2]
    zeros = z.detach() * 0
    ones = zeros + 1
    cosz, sinz = torch.cos(z), torch.sin(z)
    zmat = torch.stack([cosz, -sinz, zeros, sinz, cosz, zeros, zeros, zeros, ones], dim=1).reshape(B, 3, 3)
    cosy, siny = torch.cos(y), torch.sin(y)
    ymat = torch.stack([cosy, zeros, siny, zeros, ones, zeros, -siny, zeros, cosy], dim=1).reshape(B, 3, 3)
    cosx, sinx = torch.cos(x), torch.sin(x)
    xmat = torch.stack([ones, zeros, zeros, zeros, cosx, -sinx, zeros, sinx, cosx], dim=1).reshape(B, 3, 3)
    return xmat @ ymat @ zmat


_grids = {}


def pixel_grid(H, W, dtype):
    """(1, 3, H*W) homogeneous pixel coordinates [u, v, 1], cached (the reference's pixel_coords)."""
    key = (H, W, dtype)
    if key not in _grids:
        v, u = torch.meshgrid(torch.arange(H, dtype=dtype), torch.arange(W, dtype=dtype), indexing="ij")
        _grids[key] = torch.stack([u, v, torch.ones_like(u)]).reshape(1, 3, H * W)
    return _grids[key]


def inverse_warp(img, depth, pose, K, min_depth=1e-3):
    """img (B,C,H,W), depth (B,1,H,W), pose (B,6) = P_{t->s} [t, euler], K (B,3,3).
    Returns warped (B,C,H,W), valid (B,1,H,W), computed_depth (B,1,H,W)."""
    B, C, H, W = img.shape
    cam = (torch.inverse(K) @ pixel_grid(H, W, img.dtype)) * depth.reshape(B, 1, H * W)  # (B,3,HW)
    R = euler2mat(pose[:, 3:])
    t = pose[:, :3].unsqueeze(-1)
    P = K @ (R @ cam + t)  # (B,3,HW): X_s = R X_t + t, projected
    Z = P[:, 2:3].clamp(min=min_depth)
    u = P[:, 0:1] / Z
    v = P[:, 1:2] / Z
    xn = 2 * u / (W - 1) - 1
    yn = 2 * v / (H - 1) - 1
    grid = torch.cat([xn, yn], dim=1).reshape(B, 2, H, W).permute(0, 2, 3, 1)
    warped = F.grid_sample(img, grid, mode="bilinear", padding_mode="zeros", align_corners=True)
    valid = ((xn.abs() <= 1) & (yn.abs() <= 1)).to(img.dtype).reshape(B, 1, H, W)
    return warped, valid, Z.reshape(B, 1, H, W)


def make_inputs(B, C, H, W, seed=12345):
    """Inputs in the spirit of the C++ benchmark (textured image, 3..50 m depth, driving ego-motion,
    KITTI intrinsics scaled to W x H); not bit-identical to it, which timing does not need."""
    g = torch.Generator().manual_seed(seed)
    uni = lambda *s: torch.rand(*s, generator=g) * 2 - 1  # noqa: E731
    sx, sy = W / 1242.0, H / 375.0
    fx, fy = 721.5377 * sx, 721.5377 * sy
    cx, cy = 609.5593 * sx + (sx - 1) / 2, 172.854 * sy + (sy - 1) / 2
    K = torch.tensor([[fx, 0, cx], [0, fy, cy], [0, 0, 1]], dtype=torch.float64).float().expand(B, 3, 3).clone()

    ys = torch.arange(H, dtype=torch.float64).reshape(1, H, 1)
    xs = torch.arange(W, dtype=torch.float64).reshape(1, 1, W)
    b = torch.arange(B, dtype=torch.float64).reshape(B, 1, 1, 1)
    c = torch.arange(C, dtype=torch.float64).reshape(1, C, 1, 1)
    fxs, fys = xs * 832.0 / W, ys * 256.0 / H
    img = (0.5 + 0.20 * torch.sin(0.021 * fxs + 0.013 * fys + 0.7 * b + 0.5 * c)
           + 0.12 * torch.sin(0.090 * fxs - 0.070 * fys + 1.3 * c)
           + 0.08 * torch.sin(0.410 * fxs + 0.330 * fys + 0.7 * b)
           + 0.06 * uni(B, C, H, W).double()).clamp(0, 1).float()

    facade = 8.0 + 42.0 * (0.5 + 0.5 * torch.sin(6.283 * (1.7 * xs / W + 0.1 * b)))  # (B,1,1,W)
    row = ys - cy
    ground = torch.where(row > 0, 1.65 * fy / row.clamp(min=1e-9), torch.full_like(row, float("inf")))
    d = torch.minimum(facade, ground)
    d = d * (1 + 0.1 * torch.sin(0.05 * xs) * torch.cos(0.07 * ys) + 0.02 * uni(B, 1, H, W).double())
    depth = d.clamp(3, 50).float()

    s = torch.tensor([1.0 if i % 2 == 0 else -1.0 for i in range(B)])
    pose = torch.stack([0.02 * uni(B), 0.01 * uni(B), s * (0.5 + 0.05 * uni(B)),
                        0.005 * uni(B), 0.01 * (0.5 + 0.5 * uni(B).abs()) * s, 0.003 * uni(B)], dim=1).float()
    grad_warped = uni(B, C, H, W)
    grad_depth = 0.1 * uni(B, 1, H, W)
    return img.contiguous(), depth.contiguous(), pose.contiguous(), K, grad_warped, grad_depth


def time_calls(fn, seconds, min_calls):
    for _ in range(3):
        fn()
    times = []
    start = time.perf_counter()
    while len(times) < min_calls or time.perf_counter() - start < seconds:
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times) * 1e3, min(times) * 1e3, len(times)


def load_ours(path):
    """{(pass, H, W, threads): median ms} from Google Benchmark JSON (aggregates or plain runs)."""
    with open(path) as f:
        data = json.load(f)
    runs = {}
    for bm in data["benchmarks"]:
        if bm.get("run_type") == "aggregate" and bm.get("aggregate_name") != "median":
            continue
        name = bm.get("run_name", bm["name"])
        parts = name.split("/")
        kind = {"BM_InverseWarpForward": "fwd", "BM_InverseWarpForwardBackward": "fwd+bwd"}.get(parts[0])
        if kind is None:
            continue
        kv = dict(p.split(":") for p in parts[1:] if ":" in p)
        scale = {"ns": 1e-6, "us": 1e-3, "ms": 1.0, "s": 1e3}[bm.get("time_unit", "ns")]
        key = (kind, int(kv["H"]), int(kv["W"]), int(kv["threads"]))
        runs.setdefault(key, []).append(bm["real_time"] * scale)
    return {k: statistics.median(v) for k, v in runs.items()}


def main():
    sizes = [tuple(int(x) for x in s.split("x")) for s in args.sizes.split(",")]
    threads = [int(t) for t in args.threads.split(",")]
    B, C = args.batch, 3
    print(f"torch {torch.__version__}, {sys.executable}, malloc tuning "
          f"{'off' if args.no_malloc_tuning else 'on'}, {os.cpu_count()} CPUs, B={B} C={C} float32")
    results = {}
    for H, W in sizes:
        img, depth, pose, K, gw, gd = make_inputs(B, C, H, W)
        img_r, depth_r, pose_r = (x.clone().requires_grad_(True) for x in (img, depth, pose))
        with torch.no_grad():
            _, valid, _ = inverse_warp(img, depth, pose, K)
        print(f"{H}x{W}: valid fraction {valid.mean().item():.3f}")

        def fwd():
            with torch.no_grad():
                return inverse_warp(img, depth, pose, K)

        def fwd_bwd():
            warped, _, cd = inverse_warp(img_r, depth_r, pose_r, K)
            return torch.autograd.grad([warped, cd], [img_r, depth_r, pose_r], [gw, gd])

        for n in threads:
            torch.set_num_threads(n)
            for kind, fn in (("fwd", fwd), ("fwd+bwd", fwd_bwd)):
                med, mn, calls = time_calls(fn, args.time, args.min_calls)
                results[(kind, H, W, n)] = med
                print(f"  torch {kind:8s} {H}x{W} threads={n}: median {med:8.2f} ms  min {mn:8.2f} ms  ({calls} calls)",
                      flush=True)

    print("\nsummary (median ms)")
    print(f"{'pass':8s} {'size':8s} {'thr':>3s} {'torch':>9s}" + ("   {:>9s} {:>7s}".format("ours", "ratio") if args.ours else ""))
    ours = load_ours(args.ours) if args.ours else {}
    for key in sorted(results, key=lambda k: (k[0], -k[1], k[3])):
        kind, H, W, n = key
        line = f"{kind:8s} {H}x{W:<4d} {n:3d} {results[key]:9.2f}"
        if key in ours:
            line += f"   {ours[key]:9.3f} {results[key] / ours[key]:7.1f}x"
        print(line)
    for kind in ("fwd", "fwd+bwd"):
        for H, W in sizes:
            if (kind, H, W, 1) in results and (kind, H, W, 2) in results:
                sp = results[(kind, H, W, 1)] / results[(kind, H, W, 2)]
                extra = ""
                if (kind, H, W, 1) in ours and (kind, H, W, 2) in ours:
                    extra = f", ours {ours[(kind, H, W, 1)] / ours[(kind, H, W, 2)]:.2f}x"
                print(f"2-thread speedup {kind:8s} {H}x{W}: torch {sp:.2f}x{extra}")


if __name__ == "__main__":
    main()
