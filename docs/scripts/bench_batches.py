"""Writes the four closed-loop batches of the side-by-side timings in docs/performance.md as
`mpcbo simulate --input` files: known loops under SPEC's model and `authors-bo` (starts
p, v ~ U[0, 10], log10 CAV weights ~ U[-2, 2], human weights on the 9x9 grid, 300 steps at
most), and the evaluation's svo and bayopt loops under `authors-sim` (p1 = 0, v1 = 10,
p2 ~ U[-10, 10], v2 ~ U[5, 12], log10 human weights ~ U[-2, 2], 200 steps at most), the
distributions of `sim::throughput`, drawn with Python's `random`.

    python3 docs/scripts/bench_batches.py OUT_DIR [N] [FIRST_SEED]

N loops per batch (default 900), seeds FIRST_SEED .. FIRST_SEED + 3 (default 21). The bayopt
batch needs `--map` (a 9x9 weight table) when it is simulated.
"""
import json
import os
import random
import sys


def log_weight(r):
    return 10 ** r.uniform(-2, 2)


def grid_weight(r):
    return 10 ** (-2 + 0.5 * r.randrange(9))


def known(model, seed, n):
    r = random.Random(seed)
    for _ in range(n):
        omega1 = [log_weight(r), log_weight(r)]
        yield dict(strategy="known", omega1=omega1, p1=r.uniform(0, 10), v1=r.uniform(0, 10),
                   p2=r.uniform(0, 10), v2=r.uniform(0, 10),
                   omega2=[grid_weight(r), grid_weight(r)], model=model, steps_max=300)


def evaluation(strategy, seed, n):
    r = random.Random(seed)
    for _ in range(n):
        yield dict(strategy=strategy, p1=0.0, v1=10.0, p2=r.uniform(-10, 10),
                   v2=r.uniform(5, 12), omega2=[log_weight(r), log_weight(r)],
                   model="authors-sim", steps_max=200)


def main():
    out = sys.argv[1]
    n = int(sys.argv[2]) if len(sys.argv) > 2 else 900
    seed = int(sys.argv[3]) if len(sys.argv) > 3 else 21
    os.makedirs(out, exist_ok=True)
    batches = {
        "known_spec": known("spec", seed, n),
        "known_abo": known("authors-bo", seed + 1, n),
        "svo": evaluation("svo", seed + 2, n),
        "bayopt": evaluation("bayopt", seed + 3, n),
    }
    for name, lines in batches.items():
        with open(os.path.join(out, name + ".jsonl"), "w") as f:
            for line in lines:
                f.write(json.dumps(line) + "\n")


if __name__ == "__main__":
    main()
