"""``Avatar.pose`` throughput (paper Table 4: one deformation 3.56 ms, 280 FPS).

    PYTHONPATH=src python bench/bench_pose.py [--size 512] [--seconds 2] [--repeats 5]

Builds one avatar from ``toonface.sample_portrait(SIZE)``.  If it has no rig yet
(``avatar.expressions`` empty) a synthetic 52-shape basis with the avatar's vertex count is
attached and the output says so: the cost of Eq. 13 (S = S0 + B beta) depends only on the sizes.
Prints the median over REPEATS timing windows of SECONDS each, in poses/s and ms per pose.
"""
from __future__ import annotations

import argparse
import statistics
import sys
import time
from dataclasses import replace

import numpy as np


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--seconds", type=float, default=2.0)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args(argv)

    import toonface
    from toonface.apps.evaluate import synthetic_expressions

    avatar = toonface.make_avatar(toonface.sample_portrait(args.size))
    n = len(avatar.vertices)
    if avatar.expressions:
        basis = f"the avatar's own rig ({len(avatar.expressions)} shapes)"
    else:
        avatar = replace(avatar, expressions=synthetic_expressions(n, 52))
        basis = "a SYNTHETIC 52-shape basis (the avatar has no rig yet)"
    k = len(avatar.expressions)
    rng = np.random.default_rng(0)
    weights = rng.random((256, k))
    named = [dict(zip(avatar.expression_names, w)) for w in weights[:16]]
    avatar.pose(weights[0])

    def windows(rows: np.ndarray) -> list[float]:
        """Poses per second in each of REPEATS windows of SECONDS, cycling through ``rows``."""
        out = []
        for _ in range(args.repeats):
            calls, t0 = 0, time.perf_counter()
            while time.perf_counter() - t0 < args.seconds:
                avatar.pose(rows[calls % len(rows)])
                calls += 1
            out.append(calls / (time.perf_counter() - t0))
        return out

    rates = windows(weights)
    t0 = time.perf_counter()
    for i in range(200):
        avatar.pose(named[i % 16])
    named_rate = 200 / (time.perf_counter() - t0)
    med = statistics.median(rates)
    # a typical tracked frame: about 12 of the 52 weights are non-zero
    sparse = weights.copy()
    sparse[rng.random(sparse.shape) > 12 / k] = 0.0
    sparse_rates = windows(sparse)
    batch_rates = []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        avatar.pose_batch(weights)
        batch_rates.append(len(weights) / (time.perf_counter() - t0))
    print(f"toonface {toonface.__version__} pose: {n} vertices, {k} shapes from {basis}")
    from toonface.apps.evaluate import _machine
    print(f"machine: {_machine()}, numpy {np.__version__}")
    print(f"array weights: median {med:.0f} poses/s ({1000 / med:.2f} ms/pose) over {args.repeats} x {args.seconds:.1f} s "
          f"windows (min {min(rates):.0f}, max {max(rates):.0f})")
    print(f"dict weights:  {named_rate:.0f} poses/s ({1000 / named_rate:.2f} ms/pose)")
    sm = statistics.median(sparse_rates)
    print(f"sparse array weights (~12 of {k} non-zero, a tracked frame): median {sm:.0f} poses/s ({1000 / sm:.3f} ms/pose)")
    bm = statistics.median(batch_rates)
    print(f"pose_batch (256 rows, all weights non-zero): median {bm:.0f} poses/s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
