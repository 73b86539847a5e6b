#!/usr/bin/python3
"""insta_dm through its Python bindings vs a plain PyTorch implementation of the same formulas
(tests/python/reference_impl.py, the parity suite's), same inputs, same threads, one process:
the rows of issue 17 (inverse warp fwd and fwd+bwd; forward warp alpha 2 and 3, fwd and fwd+bwd;
SSIM, L_r and L_s fwd+bwd; instance reconstruction with 0, 1, 3, 8 instances fwd+bwd; the library
part of a training step, R.objective vs insta_dm.Objective over 2 pairs). Run it through
bench/run.sh, which builds the bindings with the flags the figures need:

    bench/run.sh [--quick] [--sizes 256x832,128x416] [--batch 4] [--threads 1,2] [--repeats 7]
        [--only SUBSTRING,...] [--json FILE]

Each row: the medians of --repeats calls of each side, alternated (torch, insta_dm, torch, ...)
after a warm-up call of each, and the ratio torch / insta_dm (> 1: insta_dm is faster). "fwd" is
a forward call; "fwd+bwd" is forward, then backward of L = sum(w * outputs) with a fixed w: torch
autograd through the PyTorch implementation on one side, insta_dm.torch's autograd Functions
(whose backward is the library's analytic backward) on the other. Threads: torch.set_num_threads(n)
and insta_dm.set_num_threads(n) together. "MB moved" counts each buffer the call reads or writes
once (a lower bound of the traffic; planes_* below), "of copy bw" is that over the insta_dm time
divided by the copy bandwidth measured at the start of the run (torch copy_ of 128 MiB, read +
write, the fastest of 9, at each thread count); the inverse warp's memory floor is its bytes over
that bandwidth.

Memory: both sides allocate their outputs per call (numpy / torch), through glibc malloc. Unless
--no-malloc-tuning is given the script re-executes itself with MALLOC_MMAP_THRESHOLD_ and
MALLOC_TRIM_THRESHOLD_ raised, so that freed blocks are reused instead of returned to the kernel
(fresh pages cost ~15 us per 4 KiB here, docs/experiments.md): "reused memory", as bench_inverse_warp_torch.py.
"""
import argparse
import json
import os
import statistics
import sys
import time

MALLOC_ENV = {"MALLOC_MMAP_THRESHOLD_": str(64 * 1024 * 1024), "MALLOC_TRIM_THRESHOLD_": str(1 << 40)}


def parse_args():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--batch", type=int, default=4)
    p.add_argument("--sizes", "--size", default="256x832,128x416", help="comma-separated HxW")
    p.add_argument("--channels", type=int, default=3)
    p.add_argument("--threads", default="1,2", help="comma-separated thread counts")
    p.add_argument("--repeats", type=int, default=7, help="timed calls of each side per row (median reported)")
    p.add_argument("--dtype", default="float32", choices=["float32", "float64"])
    p.add_argument("--only", default="", help="comma-separated substrings of operation names to run")
    p.add_argument("--json", default="", help="write the rows (and the machine's copy bandwidth) here")
    p.add_argument("--flags", default="", help="the library's compiler flags, recorded in the JSON")
    p.add_argument("--no-malloc-tuning", action="store_true")
    return p.parse_args()


args = parse_args()
if not args.no_malloc_tuning and any(os.environ.get(k) != v for k, v in MALLOC_ENV.items()):
    os.environ.update(MALLOC_ENV)
    os.execv(sys.executable, [sys.executable] + sys.argv)

import warnings  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402

warnings.filterwarnings("ignore", message="scatter_reduce")  # torch 1.13: "in beta"

import insta_dm  # noqa: E402
import insta_dm.torch as idt  # noqa: E402

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "tests", "python"))
import reference_impl as R  # noqa: E402


def smooth(rng, B, C, H, W, amplitude=0.15, offset=0.5):
    y, x = np.mgrid[0:H, 0:W].astype(np.float64)
    out = np.full((B, C, H, W), float(offset))
    for b in range(B):
        for c in range(C):
            for _ in range(3):
                fx, fy, ph = rng.uniform(-3, 3), rng.uniform(-3, 3), rng.uniform(0, 6.3)
                out[b, c] += amplitude * np.sin(2 * np.pi * (fx * x / W + fy * y / H) + ph)
    return out


def make_inputs(B, C, H, W, N, dtype, seed=0):
    rng = np.random.default_rng(seed)
    K = np.array([[0.58 * W * 1.0, 0, (W - 1) / 2], [0, 1.92 * H * 0.5, (H - 1) / 2], [0, 0, 1]])
    masks = np.zeros((B, N, H, W))
    for b in range(B):
        for k in range(N):
            y0, x0 = rng.integers(0, H // 2), rng.integers(0, W // 2)
            masks[b, k, y0:y0 + H // 4, x0:x0 + W // 6] = 1
    x = dict(
        image=smooth(rng, B, C, H, W), image2=smooth(rng, B, C, H, W), image3=smooth(rng, B, C, H, W),
        depth=5 + 20 * smooth(rng, B, 1, H, W, 0.1, 0), depth2=5 + 20 * smooth(rng, B, 1, H, W, 0.1, 0),
        depth3=5 + 20 * smooth(rng, B, 1, H, W, 0.1, 0),
        pose=np.concatenate([rng.normal(0, 0.1, (B, 3)), rng.normal(0, 0.005, (B, 3))], 1),
        pose2=np.concatenate([rng.normal(0, 0.1, (B, 3)), rng.normal(0, 0.005, (B, 3))], 1),
        object_pose=np.stack([np.concatenate([rng.normal(0, 0.2, (B, 3)), rng.normal(0, 0.005, (B, 3))], 1)
                              for _ in range(N)], 1) if N else np.zeros((B, 0, 6)),
        K=np.broadcast_to(K, (B, 3, 3)).copy(), masks=masks,
        background=1 - masks.max(1, keepdims=True) if N else np.ones((B, 1, H, W)),
        weight=rng.uniform(0.2, 1, (B, 1, H, W)), valid=(rng.uniform(size=(B, 1, H, W)) < 0.9) * 1.0,
    )
    x["masks2"], x["masks3"] = np.roll(masks, W // 50, 3), np.roll(masks, -W // 50, 3)
    return {k: torch.tensor(v, dtype=dtype) for k, v in x.items()}


def backward_of(outputs, weights):
    loss = sum((o * w).sum() for o, w in zip(outputs, weights) if o is not None and o.requires_grad)
    loss.backward()


# Bytes moved, in planes of B*H*W values: each buffer a call reads or writes counted once (forward:
# its inputs and outputs; backward: its inputs, the upstream gradients and the gradients it fills),
# a lower bound of the traffic. C channels, N instances.
def planes_fw(C, N, bwd):  # forward warp: image, depth, masks -> warped, depth, valid, index, masks
    return (2 * C + 2 * N + 4) + ((3 * C + 3) if bwd else 0)


def planes_rec(C, N):  # instance reconstruction fwd + bwd (eq. 10-18)
    return 8 * C + 16 + 3 * N


PLANES_LR = lambda C: 6 * C + 5  # noqa: E731  target, synthesized, weight, valid; 3 gradients
PLANES_LS = lambda C: 2 * C + 3  # noqa: E731  depth, image; grad depth
PLANES_LG = 8                    # depth a, b, valid; D^diff; grads


def operations(x, N, C, opt_paper, opt_ref, step):
    """name -> (torch callable, insta_dm callable, planes moved); each call computes everything the
    row says. With `step`, only the training step's row."""
    t = x
    np_ = {k: v.numpy() for k, v in t.items()}
    pd = opt_paper.to_dict()
    w_img = torch.randn_like(t["image"])
    w_1 = torch.randn_like(t["depth"])

    def leaves(*names):
        return [t[n].clone().requires_grad_() for n in names]

    ops = {}
    if step:
        # the library part of a training step: target + 2 reference frames (2 pairs, both directions
        # each), N instances, every term of eq. 1, forward + backward (R.objective / insta_dm.Objective)
        ego = [t["pose"], R.pose_inverse(t["pose"]), t["pose2"], R.pose_inverse(t["pose2"])]
        pairs = [("image2", "depth2", "masks2", 0), ("image3", "depth3", "masks3", 2)]
        obj = t["object_pose"]
        engines = [insta_dm.Objective(options=opt_paper), insta_dm.Objective(options=opt_paper)]
        np_ego = [e.numpy().copy() for e in ego]

        def torch_step():
            d_t = t["depth"].clone().requires_grad_()
            egos = [e.clone().requires_grad_() for e in ego]
            objs = [obj.clone().requires_grad_() for _ in range(4)]
            p_h = torch.tensor(1.5, dtype=obj.dtype, requires_grad=True)
            total = 0
            for img, dep, msk, e in pairs:
                d_r = t[dep].clone().requires_grad_()
                _, tot, _ = R.objective([t["image"], t[img]], [d_t, d_r], [t["masks"], t[msk]],
                                        [egos[e], egos[e + 1]], [objs[e], objs[e + 1]], t["K"], p_h, pd,
                                        ambiguity=False)
                total = total + tot
            total.backward()

        def ours_step():
            for engine, (img, dep, msk, e) in zip(engines, pairs):
                engine.warp(np_["image"], np_[img], np_["depth"], np_[dep], np_["masks"], np_[msk],
                            np_ego[e], np_ego[e + 1], np_["K"])
                engine.evaluate(np_["object_pose"], np_["object_pose"], 1.5)
                engine.backward(1.0)

        per_direction = planes_fw(C, N, True) + planes_rec(C, N) + PLANES_LR(C) + PLANES_LS(C) + PLANES_LG
        ops[f"training step (target + 2 refs, N={N}) fwd+bwd"] = (torch_step, ours_step, 4 * per_direction)
        return ops

    # inverse warp (eq. 2) with the sampled ref depth (L_g's D_s), as the training loop uses it
    ops["inverse warp fwd"] = (
        lambda: R.inverse_warp(t["image"], t["depth"], t["pose"], t["K"], t["depth2"], pd),
        lambda: insta_dm.inverse_warp(np_["image"], np_["depth"], np_["pose"], np_["K"], np_["depth2"],
                                      options=opt_paper),
        2 * C + 5)  # image, depth, ref depth -> warped, valid, computed depth, sampled depth

    def torch_iw():
        img, dep, pose, ref = leaves("image", "depth", "pose", "depth2")
        w, v, z, s = R.inverse_warp(img, dep, pose, t["K"], ref, pd)
        backward_of([w, z, s], [w_img, w_1, w_1])

    def ours_iw():
        img, dep, pose, ref = leaves("image", "depth", "pose", "depth2")
        w, v, z, s = idt.InverseWarp.apply(img, dep, pose, t["K"], ref, opt_paper)
        backward_of([w, z, s], [w_img, w_1, w_1])

    ops["inverse warp fwd+bwd"] = (torch_iw, ours_iw, 5 * C + 11)

    # forward warp (eq. 3-4): paper (alpha 2, splat) and reference (alpha 3, inverse resample; its
    # fwd+bwd undetached, so that the backward reaches depth and pose)
    opt_nd = opt_ref.replace(detach_forward_warp=False)
    for label, opt_f, opt_b in [("a=2 (paper)", opt_paper, opt_paper), ("a=3 (reference)", opt_ref, opt_nd)]:
        o_f, o_b = opt_f.to_dict(), opt_b.to_dict()
        ops[f"forward warp {label} fwd"] = (
            lambda o=o_f: R.forward_warp(t["image"], t["depth"], t["pose"], t["K"], t["masks"], o, ambiguity=False),
            lambda opt=opt_f: insta_dm.forward_warp(np_["image"], np_["depth"], np_["pose"], np_["K"],
                                                    masks=np_["masks"], options=opt),
            planes_fw(C, N, False))

        def torch_fw(o=o_b):
            img, dep, pose = leaves("image", "depth", "pose")
            r = R.forward_warp(img, dep, pose, t["K"], t["masks"], o, ambiguity=False)
            backward_of([r["warped"], r["depth"]], [w_img, w_1])

        def ours_fw(opt=opt_b):
            img, dep, pose = leaves("image", "depth", "pose")
            w, d, *_ = idt.ForwardWarp.apply(img, dep, pose, t["K"], t["masks"], opt)
            backward_of([w, d], [w_img, w_1])

        ops[f"forward warp {label} fwd+bwd"] = (torch_fw, ours_fw, planes_fw(C, N, True))

    # SSIM and the losses (paper preset)
    def torch_ssim():
        a, b = leaves("image", "image2")
        backward_of([R.ssim(a, b)], [w_img])

    def ours_ssim():
        a, b = leaves("image", "image2")
        backward_of([idt.ssim(a, b)], [w_img])

    ops["SSIM fwd+bwd"] = (torch_ssim, ours_ssim, 8 * C)

    def torch_lr():
        a, b, w = leaves("image", "image2", "weight")
        R.reconstruction_loss(a, b, w, t["valid"], pd).backward()

    def ours_lr():
        a, b, w = leaves("image", "image2", "weight")
        idt.reconstruction_loss(a, b, w, t["valid"], options=opt_paper).backward()

    ops["L_r (eq. 19) fwd+bwd"] = (torch_lr, ours_lr, PLANES_LR(C))

    def torch_ls():
        (d,) = leaves("depth")
        R.smoothness_loss(d, t["image"], pd).backward()

    def ours_ls():
        (d,) = leaves("depth")
        idt.smoothness_loss(d, t["image"], options=opt_paper).backward()

    ops["L_s (eq. 21) fwd+bwd"] = (torch_ls, ours_ls, PLANES_LS(C))
    return ops


def reconstruction_op(x, N, opt_paper):
    """Instance-wise reconstruction (eq. 10-18) with N instances, fwd+bwd."""
    t = x
    pd = opt_paper.to_dict()
    w_img = torch.randn_like(t["image"])
    w_1 = torch.randn_like(t["depth"])
    names = ["image", "depth", "depth2", "background", "pose", "image2", "depth", "masks", "object_pose", "K"]
    diff = [0, 1, 2, 4, 5, 6, 8]

    def recon_args():
        args = [t[n] for n in names]
        for i in diff:
            args[i] = args[i].clone().requires_grad_()
        return args

    def torch_rec():
        rec, valid, inc, wgt, prop, _ = R.instance_reconstruction(*recon_args(), pd)
        backward_of([rec, inc, wgt], [w_img, w_1, w_1])

    def ours_rec():
        rec, valid, inc, wgt, prop = idt.InstanceReconstruction.apply(*recon_args(), opt_paper)
        backward_of([rec, inc, wgt], [w_img, w_1, w_1])

    return torch_rec, ours_rec


def copy_bandwidth(repeats=9, mib=128):
    """Read + write bytes per second of a large torch copy_ (torch's threads), the fastest of `repeats`."""
    src = torch.ones(mib * 1024 * 1024 // 4, dtype=torch.float32)
    dst = torch.empty_like(src)
    dst.copy_(src)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        dst.copy_(src)
        times.append(time.perf_counter() - t0)
    return 2 * src.numel() * 4 / min(times)


def alternated(f_torch, f_ours, repeats):
    """Medians of `repeats` calls of each side, alternated (torch, ours, torch, ...), after a warm-up
    call of each (first-touch of memory, thread pools)."""
    f_torch()
    f_ours()
    tt, to = [], []
    for _ in range(repeats):
        t0 = time.perf_counter()
        f_torch()
        t1 = time.perf_counter()
        f_ours()
        t2 = time.perf_counter()
        tt.append(t1 - t0)
        to.append(t2 - t1)
    return statistics.median(tt), statistics.median(to)


def main():
    B, C = args.batch, args.channels
    dtype = getattr(torch, args.dtype)
    itemsize = torch.tensor([], dtype=dtype).element_size()
    opt_paper, opt_ref = insta_dm.Options("paper"), insta_dm.Options("reference")
    only = [s for s in args.only.split(",") if s]
    threads = [int(v) for v in args.threads.split(",")]
    sizes = [tuple(int(v) for v in s.split("x")) for s in args.sizes.split(",")]
    load0 = os.getloadavg()
    bw = {}
    rows = []
    for n in threads:
        torch.set_num_threads(n)
        bw[n] = copy_bandwidth()
    print(f"insta_dm {insta_dm.__version__} (OpenMP {insta_dm.has_openmp()}, flags '{args.flags}') vs torch "
          f"{torch.__version__}; B={B}, C={C}, {args.dtype}; median of {args.repeats} alternated calls each; "
          "copy bandwidth " + ", ".join(f"{bw[n] / 1e9:.1f} GB/s on {n} thread{'s' * (n > 1)}" for n in threads))
    print()
    print("| size | thr | operation | torch ms | insta_dm ms | torch / insta_dm | MB moved | insta_dm GB/s | of copy bw |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for H, W in sizes:
        px = B * H * W * itemsize
        work = []  # (name, builder) in table order; inputs built once per (size, N)
        base = make_inputs(B, C, H, W, 3, dtype)
        for name, (ft, fo, planes) in operations(base, 3, C, opt_paper, opt_ref, False).items():
            work.append((name, ft, fo, planes))
        for N in (0, 1, 3, 8):
            xr = base if N == 3 else make_inputs(B, C, H, W, N, dtype)
            ft, fo = reconstruction_op(xr, N, opt_paper)
            work.append((f"instance reconstruction N={N} fwd+bwd", ft, fo, planes_rec(C, N)))
        for name, (ft, fo, planes) in operations(base, 3, C, opt_paper, opt_ref, True).items():
            work.append((name, ft, fo, planes))
        for n in threads:
            torch.set_num_threads(n)
            insta_dm.set_num_threads(n)
            for name, ft, fo, planes in work:
                if only and not any(s in name for s in only):
                    continue
                t_torch, t_ours = alternated(ft, fo, args.repeats)
                nbytes = planes * px
                row = dict(size=f"{H}x{W}", threads=n, operation=name, torch_ms=t_torch * 1e3, ours_ms=t_ours * 1e3,
                           ratio=t_torch / t_ours, bytes=nbytes, ours_bytes_per_s=nbytes / t_ours,
                           fraction_of_copy_bw=nbytes / t_ours / bw[n], floor_ms=nbytes / bw[n] * 1e3)
                rows.append(row)
                print(f"| {H}x{W} | {n} | {name} | {row['torch_ms']:.2f} | {row['ours_ms']:.2f} | {row['ratio']:.2f}x | "
                      f"{nbytes / 1e6:.0f} | {row['ours_bytes_per_s'] / 1e9:.2f} | {row['fraction_of_copy_bw'] * 100:.1f}% |",
                      flush=True)
    # the derived targets
    print()
    by = {(r["size"], r["threads"], r["operation"]): r for r in rows}
    for (size, n, name), r in by.items():
        if name == "inverse warp fwd":
            print(f"- {size}, {n} thr: inverse warp fwd memory floor {r['floor_ms']:.2f} ms (bytes / copy bandwidth); "
                  f"insta_dm {r['ours_ms'] / r['floor_ms']:.1f}x the floor")
        if name == "instance reconstruction N=8 fwd+bwd" and (size, n, "instance reconstruction N=0 fwd+bwd") in by:
            r0 = by[(size, n, "instance reconstruction N=0 fwd+bwd")]
            print(f"- {size}, {n} thr: instance reconstruction fwd+bwd, N=8 / N=0: insta_dm "
                  f"{r['ours_ms'] / r0['ours_ms']:.2f}x, torch {r['torch_ms'] / r0['torch_ms']:.2f}x")
    if len(threads) > 1:
        t1, t2 = threads[0], threads[1]
        speed = []
        for (size, n, name), r in by.items():
            if n == t2 and (size, t1, name) in by:
                speed.append((by[(size, t1, name)]["ours_ms"] / r["ours_ms"], size, name))
        if speed:
            lo = min(speed)
            print(f"- {t1} -> {t2} threads, insta_dm: speed-up {min(s for s, *_ in speed):.2f}x "
                  f"({lo[1]} {lo[2]}) to {max(s for s, *_ in speed):.2f}x")
    load1 = os.getloadavg()
    print(f"- load average (1 min) at start {load0[0]:.2f}, at end {load1[0]:.2f}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(dict(insta_dm=insta_dm.__version__, torch=torch.__version__, flags=args.flags, batch=B,
                           channels=C, dtype=args.dtype, repeats=args.repeats,
                           copy_bandwidth_bytes_per_s={str(n): v for n, v in bw.items()},
                           loadavg_start=load0, loadavg_end=load1, rows=rows), f, indent=1)
        print(f"- JSON: {args.json}")


if __name__ == "__main__":
    main()
