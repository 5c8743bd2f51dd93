"""``predict`` through the path ``auto`` chose against ``predict`` through eager float32, in one process, on
real samples: whether what ``auto`` measured is what a user gets.

    .venv/bin/python benchmarks/predict_paths.py MODEL DATA [--rounds 10] [--calls 20]

MODEL: a model file or checkpoint; DATA: a data set whose test samples are read. The two models are loaded
side by side (``auto`` measures once, or takes its cached choice), then called alternately, a round of CALLS
batch-1 ``predict`` calls each after 3 untimed ones, every other round in the other order. Prints each
one's median and interquartile range, and their ratio.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import tridentnet


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("model", type=Path)
    parser.add_argument("data", type=Path)
    parser.add_argument("--rounds", type=int, default=10)
    parser.add_argument("--calls", type=int, default=20)
    args = parser.parse_args()
    samples = []
    for f in sorted((args.data / "test").glob("*/graphs/*.json"))[::7]:
        try:
            samples.append(tridentnet.read_sample(f))
        except tridentnet.TridentError:  # a context frame (poses for the targets), not a sample
            continue
        if len(samples) == args.calls:
            break
    auto = tridentnet.load(args.model)
    eager = tridentnet.load(args.model, backend="eager", precision="fp32")
    models = {f"auto ({auto.precision}/{auto.backend})": auto, "eager fp32": eager}
    times: dict[str, list[float]] = {name: [] for name in models}
    order = list(models.items())
    for r in range(args.rounds):
        for name, model in order if r % 2 == 0 else order[::-1]:
            for sample in samples[:3]:
                model.predict(sample)
            for sample in samples:
                start = time.perf_counter()
                model.predict(sample)
                times[name].append(time.perf_counter() - start)
    if auto.choice is not None:
        print(f"auto: {auto.choice.reason}")
    medians = {}
    for name, t in times.items():
        q1, q2, q3 = statistics.quantiles(t, n=4)
        medians[name] = q2
        print(f"{name:<22} predict median {q2 * 1e3:6.2f} ms  IQR {q1 * 1e3:.2f}-{q3 * 1e3:.2f} ms  ({len(t)} calls)")
    a, e = medians.values()
    print(f"auto's path through predict: {e / a:.2f}x eager's speed")


if __name__ == "__main__":
    main()
