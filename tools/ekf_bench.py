"""Cost of one `ekf` step in pure Python: median µs per step over repeated timed blocks.

Feeds a recorded realistic-noise Test#1 input sequence (so every branch of a normal step runs)
and times blocks of steps with time.perf_counter_ns; prints the median and spread per block,
and checks under tracemalloc that stepping allocates nothing that stays.

    python tools/ekf_bench.py                 # dt = 1 ms and 10 ms
    python tools/ekf_bench.py --steps 20000 --blocks 30
    python tools/ekf_bench.py --set c_rate_max=1e9   # without the trust region
"""

from __future__ import annotations

import argparse
import platform
import statistics
import sys
import time
import tracemalloc
from dataclasses import replace

from canest.core.ekf import EkfEstimator
from canest.core.params import Params
from canest.sim.scenarios import get_scenario
from canest.sim.sensors import NOISE_LEVELS
from canest.sim.vehicle import VehicleSim


def inputs(dt: float, n: int) -> list[tuple[float, float, float, float, float]]:
    """n samples (t, r, a_y, V_x, δ) of realistic-noise Test#1 at interval dt."""
    p = Params(dt=dt, sensors=NOISE_LEVELS["realistic"])
    sc = get_scenario("test1", p.vehicle)
    sim = VehicleSim(sc, p, dt, seed=0)
    out = []
    for _ in range(min(n, sim.n)):
        s = sim.sample()
        out.append((s.t, s.r_meas, s.ay_meas, s.vx_meas, s.steer_meas / sc.steering_ratio))
    return out


def bench(
    dt: float, steps: int, blocks: int, tuning: dict[str, float] | None = None
) -> tuple[float, float, float, int]:
    p = Params(dt=dt).with_exact_nominal()
    if tuning:
        p = replace(p, ekf=replace(p.ekf, **tuning))
    data = inputs(dt, steps)
    est = EkfEstimator(p)
    step = est.step
    for row in data[: len(data) // 4]:  # warm up (and converge)
        step(*row)
    per_block = []
    clock = time.perf_counter_ns
    for _ in range(blocks):
        t0 = clock()
        for t, r, ay, vx, d in data:
            step(t, r, ay, vx, d)
        per_block.append((clock() - t0) / len(data) / 1000.0)
        est.reset()
    # Allocation: growth of traced memory over 10 000 steps, after one traced pass over the
    # inputs (so that every float the estimator holds, the window re-fit's too, which starts
    # seconds into the run, was already replaced once under tracing).
    est.reset()
    tracemalloc.start()
    n = len(data)
    warm = max(1000, n)
    for i in range(warm):
        t, r, ay, vx, d = data[i % n]
        step(t, r, ay, vx, d)
    before = tracemalloc.get_traced_memory()[0]
    for i in range(warm, warm + 10000):
        t, r, ay, vx, d = data[i % n]
        step(t, r, ay, vx, d)
    after = tracemalloc.get_traced_memory()[0]
    tracemalloc.stop()
    return (statistics.median(per_block), min(per_block), max(per_block), after - before)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=20000)
    ap.add_argument("--blocks", type=int, default=15)
    ap.add_argument("--dt", action="append", type=float)
    ap.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="override an EkfTuning field",
    )
    a = ap.parse_args(argv)
    tuning = {k: float(v) for k, v in (x.split("=", 1) for x in a.set)}
    print(
        f"# {platform.platform()}, {platform.processor() or 'cpu?'}, "
        f"Python {platform.python_version()}, tuning={tuning}"
    )
    for dt in a.dt or [0.001, 0.01]:
        med, lo, hi, grew = bench(dt, a.steps, a.blocks, tuning)
        print(
            f"dt = {dt * 1000:g} ms: median {med:.2f} µs/step (min {lo:.2f}, max {hi:.2f}; "
            f"{a.blocks} blocks of {a.steps} steps); traced memory growth over 10 000 "
            f"steps: {grew} B"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
