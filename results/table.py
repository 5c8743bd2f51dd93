"""Markdown rows of evaluation reports: python results/table.py NAME=eval.json ... (the first row's floor and
ceiling rows, follow the plan and ground truth, are printed once, from the first report)."""

from __future__ import annotations

import json
import sys

COLUMNS = ("ade_full", "fde", "mde", "dac_full", "min_ade_12", "wrong_side")


def row(name: str, values: dict, modes: dict | None = None) -> str:
    cells = []
    for c in COLUMNS:
        v = values.get(c)
        ci = values.get("ci95", {}).get(c)
        interval = f" [{ci[0]:.2f}, {ci[1]:.2f}]" if ci and c in ("ade_full", "fde", "dac_full") else ""
        cells.append("-" if v is None else f"{v:.3f}{interval}")
    if modes:
        cells.append(f"{modes['entropy_mean']:.2f} ± {modes['entropy_std']:.3f}")
        cells.append(f"{modes['argmax_distinct']}")
        cells.append(f"{modes['final_point_spread_m']:.2f}")
    else:
        cells += ["-", "-", "-"]
    return f"| {name} | " + " | ".join(cells) + " |"


def main() -> None:
    reports = [(a.split("=", 1)[0], json.load(open(a.split("=", 1)[1]))) for a in sys.argv[1:]]
    print("| run | ADE_FULL [95 %] | FDE [95 %] | MDE | DAC_FULL [95 %] | minADE_12 | wrong side | prior entropy | "
          "modes used | mode spread (m) |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for name, report in reports:
        model = next(iter(report["results"].values()))
        print(row(f"{name} (`{report['recipe']}`)", model, report["modes"]))
    first = reports[0][1]["results"]
    print(row("*follow the plan*", first["follow the plan"]))
    print(row("*ground truth*", first["ground truth"]))


if __name__ == "__main__":
    main()
