"""Per-pair timings of the three scene matchers (and PnP), single thread and all threads.

Run: ``python bench/bench_scenematch.py [--pairs easy|hard|landsat] [--n 50] [--checkpoint CKPT]``.
Prints median and 90th percentile per pair in ms: CPU time with one thread, wall time with all
threads. On a shared machine the wall times depend on what else runs; the CPU times less so.
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import numpy as np


def set_threads(n: int) -> None:
    import cv2
    import torch

    cv2.setNumThreads(n)
    torch.set_num_threads(n)


def bench(matcher, pairs, clock) -> np.ndarray:
    from navtrade.scenematch import pnp

    K = pnp.camera_matrix(128)
    t = np.zeros((len(pairs), 2))
    matcher.estimate_affine(pairs.ref[0], pairs.img[0])  # warm-up
    for k in range(len(pairs)):
        t0 = clock()
        A = matcher.estimate_affine(pairs.ref[k], pairs.img[k])
        t1 = clock()
        if A is not None:
            u, w = pnp.correspondences(A, pairs.corner_px[k], 5.0, 128)
            pnp.solve_position(u, w, K, pnp.DEFAULT_METHOD)
        t[k] = (t1 - t0, clock() - t1)
    return t * 1e3


def main() -> None:
    from navtrade.scenematch.data import test_pairs
    from navtrade.scenematch.matchers import MATCHERS, get_matcher

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--pairs", default="easy")
    p.add_argument("--n", type=int, default=50)
    p.add_argument("--checkpoint", default=None)
    args = p.parse_args()
    pairs = test_pairs(args.pairs, args.n)
    ncpu = os.cpu_count() or 1
    print(f"{platform.processor() or platform.machine()}, {ncpu} CPUs, {len(pairs)} '{args.pairs}' pairs, load {os.getloadavg()[0]:.2f}")
    print(f"{'matcher':8s} {'threads':>7s} {'clock':>5s} {'match med':>9s} {'match p90':>9s} {'pnp med':>8s} {'total med':>9s}  (ms)")
    for name in MATCHERS:
        m = get_matcher(name, args.checkpoint)
        for threads, clock, cname in ((1, time.process_time, "cpu"), (ncpu, time.perf_counter, "wall")):
            set_threads(threads)
            t = bench(m, pairs, clock)
            print(f"{name:8s} {threads:7d} {cname:>5s} {np.median(t[:, 0]):9.2f} {np.percentile(t[:, 0], 90):9.2f} "
                  f"{np.median(t[:, 1]):8.3f} {np.median(t.sum(1)):9.2f}")
    set_threads(1)


if __name__ == "__main__":
    main()
