"""Markdown rows of evaluation reports: python scripts/table.py NAME=eval.json ... (the first row's floor and
ceiling rows, follow the plan and ground truth, are printed once, from the first report; a report made under the
drivable mode selection adds the same model's prior arg-max row)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

COLUMNS = ("ade_full", "fde", "mde", "dac_full", "min_ade_12", "wrong_side", "turn_fraction")


def row(name: str, values: dict, modes: dict | None = None) -> str:
    cells = []
    for c in COLUMNS:
        v = values.get(c)
        ci = values.get("ci95", {}).get(c)
        interval = f" [{ci[0]:.2f}, {ci[1]:.2f}]" if ci and c in ("ade_full", "fde", "dac_full") else ""
        cells.append("-" if v is None or v != v else f"{v:.3f}{interval}")
    if modes:
        cells.append(f"{modes['entropy_mean']:.2f} ± {modes['entropy_std']:.3f}")
        cells.append(f"{modes['argmax_distinct']}")
        cells.append(f"{modes['final_point_spread_m']:.2f}")
    else:
        cells += ["-", "-", "-"]
    return f"| {name} | " + " | ".join(cells) + " |"


def criteria(report: dict) -> None:
    """The acceptance checks of the learning issue for one report, as markdown rows."""
    res = report["results"]
    model, plan, truth = next(iter(res.values())), res["follow the plan"], res["ground truth"]
    modes = report["modes"]

    def outside(key: str) -> bool:
        (lo, hi), (plo, phi) = model["ci95"][key], plan["ci95"][key]
        return lo > phi if key == "dac_full" else hi < plo

    rows = [(f"beats follow the plan on {k.upper()} outside the intervals", f"{model[k]:.3f} vs {plan[k]:.3f}",
             outside(k)) for k in ("ade_full", "fde", "mde", "dac_full")]
    rows += [
        ("DAC_FULL >= 0.90", f"{model['dac_full']:.3f}", model["dac_full"] >= 0.90),
        ("DAC_FULL within 0.07 of the ground truth's", f"{model['dac_full']:.3f} vs {truth['dac_full']:.3f}",
         truth["dac_full"] - model["dac_full"] <= 0.07),
        ("minADE_12 <= 0.6 x ADE_FULL", f"{model['min_ade_12']:.3f} vs {0.6 * model['ade_full']:.3f}",
         model["min_ade_12"] <= 0.6 * model["ade_full"]),
        ("the prior's entropy varies across samples", f"{modes['entropy_std']:.3f} nats std "
         f"({modes['entropy_min']:.2f}-{modes['entropy_max']:.2f})", modes["entropy_std"] > 0.01),
        ("more than one mode is the arg-max somewhere", f"{modes['argmax_distinct']} modes "
         f"({max(modes['argmax_counts'])} of {sum(modes['argmax_counts'])} samples on one)",
         modes["argmax_distinct"] > 1),
        ("wrong-side rate on turns < 5 %", f"{100 * model['wrong_side']:.1f} %", model["wrong_side"] < 0.05),
    ]
    print("| criterion | measured | met |")
    print("|---|---|---|")
    for name, value, ok in rows:
        print(f"| {name} | {value} | {'yes' if ok else '**no**'} |")


def _named_report(arg: str) -> tuple[str, dict]:
    """NAME=eval.json -> (NAME, the report)."""
    name, sep, path = arg.partition("=")
    if not sep:
        raise argparse.ArgumentTypeError(f"{arg!r} is not NAME=eval.json")
    return name, _load(path)


def _load(path: str) -> dict:
    try:
        return json.loads(Path(path).read_text())
    except (OSError, ValueError) as error:  # a missing or unreadable report
        raise argparse.ArgumentTypeError(str(error)) from None


def main() -> None:
    parser = argparse.ArgumentParser(description="Markdown rows or acceptance checks of evaluation reports.")
    group = parser.add_mutually_exclusive_group(required=True)
    group.add_argument("reports", nargs="*", default=[], type=_named_report, metavar="NAME=eval.json")
    group.add_argument("--criteria", type=_load, metavar="eval.json", help="the acceptance checks of one report")
    args = parser.parse_args()
    if args.criteria is not None:
        criteria(args.criteria)
        return
    reports = args.reports
    print("| run | ADE_FULL [95 %] | FDE [95 %] | MDE | DAC_FULL [95 %] | minADE_12 | wrong side | turn fraction | "
          "prior entropy | modes used | mode spread (m) |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for name, report in reports:
        model = next(iter(report["results"].values()))
        selection = report.get("selection", "prior")
        label = f"`{report['recipe']}`" + (f", selection {selection}" if selection != "prior" else "")
        print(row(f"{name} ({label})", model, report["modes"]))
        if "prior arg-max" in report["results"]:  # the same model driving the prior's arg-max
            print(row(f"{name}, the prior's arg-max", report["results"]["prior arg-max"]))
    first = reports[0][1]["results"]
    print(row("*follow the plan*", first["follow the plan"]))
    print(row("*ground truth*", first["ground truth"]))


if __name__ == "__main__":
    try:
        main()
    except KeyError as error:  # a JSON file that is not an evaluation report
        sys.exit(f"table.py: not an evaluation report (no {error})")
