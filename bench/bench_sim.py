"""Benchmark of the simulated cell; same as `robot-app bench sim`.

    python bench/bench_sim.py --samples 20
"""

import argparse

from bench.sim import run_benchmark

if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--samples", type=int, default=10)
    parser.add_argument("--garment", default="long_sleeve")
    parser.add_argument("--vertices", type=int, default=400)
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    run_benchmark(args.samples, args.garment, args.vertices, args.workers)
