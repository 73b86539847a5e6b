#!/usr/bin/python3
"""insta_dm through its Python bindings vs a plain PyTorch implementation of the same formulas
(tests/python/reference_impl.py, the parity suite's), same inputs, same threads, one process.

    PYTHONPATH=build/python /usr/bin/python3 bench/bench_python.py [--batch 4] [--size 256x832]
        [--threads 1,2] [--repeats 9] [--dtype float32]

For every operation and thread count it prints the median wall time of --repeats timed calls (after
a warm-up call) of each side and the ratio torch / insta_dm (> 1: insta_dm is faster). "fwd" is a
forward call; "fwd+bwd" is forward, then backward of L = sum(w * outputs) with a fixed w:
torch autograd through the PyTorch implementation on one side, insta_dm.torch's autograd Functions
(whose backward is the library's analytic backward) on the other. Threads: torch.set_num_threads(n)
and insta_dm.set_num_threads(n) (the library's OpenMP loops) together.

Memory: both sides allocate their outputs per call (numpy / torch), through glibc malloc. Unless
--no-malloc-tuning is given the script re-executes itself with MALLOC_MMAP_THRESHOLD_ and
MALLOC_TRIM_THRESHOLD_ raised, so that freed blocks are reused instead of returned to the kernel
(fresh pages cost ~15 us per 4 KiB here, docs/experiments.md): "reused memory", as bench_inverse_warp_torch.py.
"""
import argparse
import os
import statistics
import sys
import time

MALLOC_ENV = {"MALLOC_MMAP_THRESHOLD_": str(64 * 1024 * 1024), "MALLOC_TRIM_THRESHOLD_": str(1 << 40)}


def parse_args():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--batch", type=int, default=4)
    p.add_argument("--size", default="256x832", help="HxW")
    p.add_argument("--channels", type=int, default=3)
    p.add_argument("--instances", type=int, default=3, help="N of the instance-wise reconstruction")
    p.add_argument("--threads", default="1,2", help="comma-separated thread counts")
    p.add_argument("--repeats", type=int, default=9, help="timed calls per configuration (median reported)")
    p.add_argument("--dtype", default="float32", choices=["float32", "float64"])
    p.add_argument("--only", default="", help="comma-separated substrings of operation names to run")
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
        image=smooth(rng, B, C, H, W), image2=smooth(rng, B, C, H, W),
        depth=5 + 20 * smooth(rng, B, 1, H, W, 0.1, 0), depth2=5 + 20 * smooth(rng, B, 1, H, W, 0.1, 0),
        pose=np.concatenate([rng.normal(0, 0.1, (B, 3)), rng.normal(0, 0.005, (B, 3))], 1),
        object_pose=np.stack([np.concatenate([rng.normal(0, 0.2, (B, 3)), rng.normal(0, 0.005, (B, 3))], 1)
                              for _ in range(N)], 1),
        K=np.broadcast_to(K, (B, 3, 3)).copy(), masks=masks,
        background=1 - masks.max(1, keepdims=True),
        weight=rng.uniform(0.2, 1, (B, 1, H, W)), valid=(rng.uniform(size=(B, 1, H, W)) < 0.9) * 1.0,
    )
    return {k: torch.tensor(v, dtype=dtype) for k, v in x.items()}


def timed(fn, repeats):
    fn()  # warm-up (first-touch of memory, thread pools)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), min(times)


def backward_of(outputs, weights):
    loss = sum((o * w).sum() for o, w in zip(outputs, weights) if o is not None and o.requires_grad)
    loss.backward()


def operations(x, opt_paper, opt_ref):
    """name -> (torch callable, insta_dm callable); each call computes everything the row says."""
    t = x
    np_ = {k: v.numpy() for k, v in t.items()}
    pd, rd = opt_paper.to_dict(), opt_ref.to_dict()
    w_img = torch.randn_like(t["image"])
    w_1 = torch.randn_like(t["depth"])

    def leaves(*names):
        return [t[n].clone().requires_grad_() for n in names]

    ops = {}
    # inverse warp (eq. 2) with the sampled ref depth (L_g's D_s), as the training loop uses it
    ops["inverse_warp fwd"] = (
        lambda: R.inverse_warp(t["image"], t["depth"], t["pose"], t["K"], t["depth2"], pd),
        lambda: insta_dm.inverse_warp(np_["image"], np_["depth"], np_["pose"], np_["K"], np_["depth2"],
                                      options=opt_paper))

    def torch_iw():
        img, dep, pose, ref = leaves("image", "depth", "pose", "depth2")
        w, v, z, s = R.inverse_warp(img, dep, pose, t["K"], ref, pd)
        backward_of([w, z, s], [w_img, w_1, w_1])

    def ours_iw():
        img, dep, pose, ref = leaves("image", "depth", "pose", "depth2")
        w, v, z, s = idt.InverseWarp.apply(img, dep, pose, t["K"], ref, opt_paper)
        backward_of([w, z, s], [w_img, w_1, w_1])

    ops["inverse_warp fwd+bwd"] = (torch_iw, ours_iw)

    # forward warp (eq. 3-4), paper (alpha 2, splat) and reference (alpha 3, inverse resample)
    for label, opt, o in [("paper a=2", opt_paper, pd), ("reference a=3", opt_ref, rd)]:
        ops[f"forward_warp {label} fwd"] = (
            lambda o=o: R.forward_warp(t["image"], t["depth"], t["pose"], t["K"], t["masks"], o, ambiguity=False),
            lambda opt=opt: insta_dm.forward_warp(np_["image"], np_["depth"], np_["pose"], np_["K"],
                                                  masks=np_["masks"], options=opt))
    opt_nd = opt_ref.replace(detach_forward_warp=False)
    for label, opt in [("paper a=2", opt_paper), ("reference a=3 undetached", opt_nd)]:
        o = opt.to_dict()

        def torch_fw(o=o):
            img, dep, pose = leaves("image", "depth", "pose")
            r = R.forward_warp(img, dep, pose, t["K"], t["masks"], o, ambiguity=False)
            backward_of([r["warped"], r["depth"]], [w_img, w_1])

        def ours_fw(opt=opt):
            img, dep, pose = leaves("image", "depth", "pose")
            w, d, *_ = idt.ForwardWarp.apply(img, dep, pose, t["K"], t["masks"], opt)
            backward_of([w, d], [w_img, w_1])

        ops[f"forward_warp {label} fwd+bwd"] = (torch_fw, ours_fw)

    # instance-wise reconstruction (eq. 10-18), N instances
    names = ["image", "depth", "depth2", "background", "pose", "image2", "depth", "masks", "object_pose", "K"]
    diff = [0, 1, 2, 4, 5, 6, 8]

    def recon_args():
        args = [t[n] for n in names]
        for i in diff:
            args[i] = args[i].clone().requires_grad_()
        return args

    ops["instance_reconstruction fwd"] = (
        lambda: R.instance_reconstruction(*(t[n] for n in names), pd),
        lambda: insta_dm.instance_reconstruction(*(np_[n] for n in names), options=opt_paper))

    def torch_rec():
        rec, valid, inc, wgt, prop, _ = R.instance_reconstruction(*recon_args(), pd)
        backward_of([rec, inc, wgt], [w_img, w_1, w_1])

    def ours_rec():
        rec, valid, inc, wgt, prop = idt.InstanceReconstruction.apply(*recon_args(), opt_paper)
        backward_of([rec, inc, wgt], [w_img, w_1, w_1])

    ops["instance_reconstruction fwd+bwd"] = (torch_rec, ours_rec)

    # SSIM and the losses
    def torch_ssim():
        a, b = leaves("image", "image2")
        backward_of([R.ssim(a, b)], [w_img])

    def ours_ssim():
        a, b = leaves("image", "image2")
        backward_of([idt.ssim(a, b)], [w_img])

    ops["ssim fwd+bwd"] = (torch_ssim, ours_ssim)
    for label, opt, o in [("paper", opt_paper, pd), ("reference", opt_ref, rd)]:
        def torch_lr(o=o):
            a, b, w = leaves("image", "image2", "weight")
            R.reconstruction_loss(a, b, w, t["valid"], o).backward()

        def ours_lr(opt=opt):
            a, b, w = leaves("image", "image2", "weight")
            idt.reconstruction_loss(a, b, w, t["valid"], options=opt).backward()

        ops[f"reconstruction_loss {label} fwd+bwd"] = (torch_lr, ours_lr)

        def torch_ls(o=o):
            (d,) = leaves("depth")
            R.smoothness_loss(d, t["image"], o).backward()

        def ours_ls(opt=opt):
            (d,) = leaves("depth")
            idt.smoothness_loss(d, t["image"], options=opt).backward()

        ops[f"smoothness_loss {label} fwd+bwd"] = (torch_ls, ours_ls)

    def torch_lg():
        a, b = leaves("depth", "depth2")
        R.geometric_consistency_loss(R.depth_inconsistency(a, b, t["valid"]), t["valid"]).backward()

    def ours_lg():
        a, b = leaves("depth", "depth2")
        idt.geometric_consistency_loss(idt.depth_inconsistency(a, b, t["valid"]), t["valid"]).backward()

    ops["depth_inconsistency+L_g fwd+bwd"] = (torch_lg, ours_lg)
    return ops


def main():
    H, W = (int(v) for v in args.size.split("x"))
    B, C, N = args.batch, args.channels, args.instances
    dtype = getattr(torch, args.dtype)
    x = make_inputs(B, C, H, W, N, dtype)
    ops = operations(x, insta_dm.Options("paper"), insta_dm.Options("reference"))
    only = [s for s in args.only.split(",") if s]
    print(f"insta_dm {insta_dm.__version__} (OpenMP {insta_dm.has_openmp()}) vs torch {torch.__version__}; "
          f"B={B}, {C}x{H}x{W}, N={N} instances, {args.dtype}, median of {args.repeats} calls (ms)")
    print(f"{'operation':40s} {'thr':>3s} {'torch':>9s} {'insta_dm':>9s} {'ratio':>7s}")
    for n in (int(v) for v in args.threads.split(",")):
        torch.set_num_threads(n)
        insta_dm.set_num_threads(n)
        for name, (f_torch, f_ours) in ops.items():
            if only and not any(s in name for s in only):
                continue
            t_torch, _ = timed(f_torch, args.repeats)
            t_ours, _ = timed(f_ours, args.repeats)
            print(f"{name:40s} {n:3d} {t_torch * 1e3:9.2f} {t_ours * 1e3:9.2f} {t_torch / t_ours:6.1f}x", flush=True)


if __name__ == "__main__":
    main()
