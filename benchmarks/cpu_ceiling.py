"""What this CPU can do at best, for the bounds in results/speed/README.md: float32 matrix-product throughput on 1 and
2 threads (a 2048 x 2048 product, oneDNN/MKL through torch) and the memory read bandwidth (summing 256 MB).

    .venv/bin/python benchmarks/cpu_ceiling.py
"""

from __future__ import annotations

import torch

from tridentnet.runtime.bench import compare


def median_seconds(fn, repeats: int = 10) -> float:  # type: ignore[no-untyped-def]
    """The bench's own timing (warm-up, then the median of repeated calls)."""
    return compare({"fn": fn}, warmup=3, rounds=1, repeats=repeats, settle=0)["fn"]["median_s"]


def main() -> None:
    n = 2048
    a, b = torch.randn(n, n), torch.randn(n, n)
    for threads in (1, 2):
        torch.set_num_threads(threads)
        print(f"float32 matmul, {threads} thread(s): {2 * n ** 3 / median_seconds(lambda: a @ b) / 1e9:.1f} GFLOP/s")
    x = torch.randn(64 * 1024 * 1024)
    torch.set_num_threads(2)
    print(f"memory read, 2 threads: {x.numel() * 4 / median_seconds(x.sum, 5) / 1e9:.1f} GB/s")


if __name__ == "__main__":
    main()
