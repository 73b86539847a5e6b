"""insta_dm.torch inside torch.nn.parallel.DistributedDataParallel over Gloo: two processes on
127.0.0.1, each with its shard (rank::2) of a batch of 4, reach the gradients of one process that
averages the two shards' losses (what DDP computes: the mean of the per-process losses' gradients),
and the same parameters after two SGD steps. The processes are started and joined here, bounded in
time. float64: the two sides differ only by the order of two additions."""
import datetime
import os
import socket
import time

import numpy as np
import torch
import torch.distributed as dist
import torch.multiprocessing as mp

import insta_dm.torch as idt
from helpers import make_K, smooth_field

B, H, W, STEPS, LR = 4, 12, 16, 2, 0.5


class Net(torch.nn.Module):
    """A DepthNet and a PoseNet in miniature around the library's inverse warp and losses."""

    def __init__(self):
        super().__init__()
        torch.manual_seed(0)
        self.depth = torch.nn.Conv2d(3, 1, 3, padding=1)
        self.pose = torch.nn.Linear(6, 6)

    def forward(self, target, source, K):
        depth = 2.0 + torch.nn.functional.softplus(self.depth(target))
        pose = 0.05 * self.pose(torch.cat([target.mean((2, 3)), source.mean((2, 3))], 1))
        warped, valid, _ = idt.inverse_warp(source, depth, pose, K)[:3]
        return idt.reconstruction_loss(target, warped, valid, valid) + 0.1 * idt.smoothness_loss(depth, target)


def data():
    rng = np.random.default_rng(3)
    target = torch.tensor(smooth_field(rng, B, 3, H, W))
    source = torch.tensor(smooth_field(rng, B, 3, H, W))
    K = torch.tensor(make_K(B, H, W, rng))
    return target, source, K


def run(model, step_loss):
    """STEPS of SGD; returns the gradients of the first step and the final parameters."""
    opt = torch.optim.SGD(model.parameters(), lr=LR)
    first = None
    for _ in range(STEPS):
        opt.zero_grad()
        step_loss().backward()
        if first is None:
            first = [p.grad.detach().clone() for p in model.parameters()]
        opt.step()
    return first, [p.detach().clone() for p in model.parameters()]


def worker(rank, world, port, out):
    torch.set_num_threads(1)
    dist.init_process_group("gloo", init_method=f"tcp://127.0.0.1:{port}", rank=rank, world_size=world,
                            timeout=datetime.timedelta(seconds=30))
    try:
        target, source, K = data()
        model = torch.nn.parallel.DistributedDataParallel(Net().double())
        shard = slice(rank, B, world)
        grads, params = run(model, lambda: model(target[shard], source[shard], K[shard]))
        torch.save({"grads": grads, "params": params}, os.path.join(out, f"rank{rank}.pt"))
    finally:
        dist.destroy_process_group()


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_ddp_two_processes_equal_one(tmp_path):
    world = 2
    ctx = mp.start_processes(worker, args=(world, free_port(), str(tmp_path)), nprocs=world, join=False,
                             start_method="spawn")
    deadline = time.monotonic() + 120
    while not ctx.join(timeout=1):
        if time.monotonic() > deadline:
            for p in ctx.processes:
                p.kill()
            raise AssertionError("the two DDP processes did not finish within 120 s")

    target, source, K = data()
    net = Net().double()
    ref_grads, ref_params = run(net, lambda: sum(net(target[r::world], source[r::world], K[r::world])
                                                 for r in range(world)) / world)
    assert any(g.abs().max() > 1e-6 for g in ref_grads)  # the losses do reach every layer
    moved = max((p - q).abs().max().item() for p, q in zip(ref_params, Net().double().parameters()))
    assert moved > 1e-4
    for r in range(world):
        got = torch.load(tmp_path / f"rank{r}.pt")
        for g, want in zip(got["grads"], ref_grads):
            torch.testing.assert_close(g, want, rtol=1e-10, atol=1e-13)
        for p, want in zip(got["params"], ref_params):
            torch.testing.assert_close(p, want, rtol=1e-10, atol=1e-13)
