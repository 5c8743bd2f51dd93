"""The paper's claims judged from the study's numbers, and the report that carries them: paper.md (the tables),
paper.json (every number) and REPORT.md (tables, figures, conditioning, the oracle, ablations and claims)."""

from __future__ import annotations

import platform
import subprocess
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from tridentnet.files import read_json, write_json, write_text
from tridentnet.study.report import (
    Reports,
    comparison,
    conditioning_table,
    format_comparison,
    stats,
    table,
    verdict,
)
from tridentnet.version import __version__

TABLE1, TABLE2, ABLATIONS = "table1-nominal", "table2-intersection", "ablations"
FOLLOW_RATE = 0.9  # the plan-conditioning claim holds when the commanded branch is taken this often
ERRORS = {"ade_full": "better", "fde": "better", "mde": "better"}

SIMULATED = """Our data is simulated on a real map, not the authors' drives. The roads, junction shapes, signals and
crossings are Helsinki's OpenStreetMap; the semantic map is rendered from it; the drives are a simulated car
with a right-lane path, lane changes, a slow lateral wander, stops at signals, correlated GPS error and an
integrated IMU heading with bias and random-walk drift. What that changes:
- the ground truth is a smooth simulated path, so every model's errors are smaller than on real drives, and the
  oracle row shows how little of them is the driver's own randomness;
- the IMU drift is our simulator's (0.25 deg/sqrt(s) random walk and a 1 deg bias), not the authors' sensor's:
  the raster baseline's DAC failure can only be as large as this drift makes it;
- there are no other road users, parked cars or pedestrians, and the semantic map is exact where the
  authors' was hand-annotated: a DAC failure here is the model's own, never the map's;
- Helsinki has traffic signals and crossings but no stop signs: STPF's stop/signal code carries signals only."""


def _base(label: str) -> str:
    """What the ablation claims call the Table 2 run an ablation is compared with."""
    return f"Table 2's {label}, seed 0"


def _commit() -> str:
    try:
        here = Path(__file__).resolve().parent
        out = subprocess.run(["git", "-C", str(here), "rev-parse", "--short", "HEAD"], capture_output=True,
                             text=True, timeout=10, check=False)
        return out.stdout.strip() or "not a git checkout"
    except (OSError, subprocess.SubprocessError):
        return "not a git checkout"


def _stats(reports: Reports, label: str, seed0: bool = False) -> dict[str, Any] | None:
    runs = reports.get(label) or []
    return stats(runs[:1] if seed0 else runs) if runs else None


def _compare_claim(claim: str, a: dict[str, Any] | None, b: dict[str, Any] | None, want: dict[str, str],
                   where: str, names: tuple[str, str] | None = None) -> dict[str, Any]:
    """``names``: what to call the two sides where the models' names do not tell them apart (an ablation and
    its base share a model name)."""
    if a is None or b is None:
        return {"claim": claim, "verdict": "cannot tell here", "evidence": f"{where}: not run"}
    got = comparison(a, b)
    first, second = names or (a["name"], b["name"])
    return {"claim": claim, "verdict": verdict(got, want), "evidence": f"{where}, {first} against {second}: "
            f"{format_comparison(got)}"}


def _half_only(reports: Reports, where: str) -> dict[str, Any]:
    claim = "The raster baseline beats STPF on ADE_HALF only"
    a, b = _stats(reports, "tridentnet"), _stats(reports, "stpf")
    if a is None or b is None:
        return {"claim": claim, "verdict": "cannot tell here", "evidence": f"{where}: not run"}
    got = comparison(a, b)
    others = [c for c, v in got.items() if c != "ade_half" and v == "better"]
    result = ("holds" if got["ade_half"] == "better" and not others else
              "does not hold" if got["ade_half"] == "worse" or others else "cannot tell here")
    return {"claim": claim, "verdict": result, "evidence": f"{where}, raster against STPF: {format_comparison(got)}"}


def _worst_waypoint(analyses: dict[str, list[dict[str, Any]]], where: str) -> dict[str, Any]:
    claim = "The worst waypoint is the last one, 78 % more often than any other (STPF)"
    runs = [a["worst_waypoint"] for a in analyses.get("stpf", [])]
    if not runs:
        return {"claim": claim, "verdict": "cannot tell here", "evidence": f"{where}: not run"}
    last = [r["last"] for r in runs]
    more = [r["last_vs_likeliest_other"] for r in runs]  # None: no other waypoint is ever the worst
    result = "holds" if all(m is None or m > 0 for m in more) else "does not hold"
    known = [m for m in more if m is not None]
    how = (f"{100 * np.mean(known):.0f} % more often than the likeliest other waypoint" if known else
           "and never any other")
    return {"claim": claim, "verdict": result,
            "evidence": f"{where}: the last waypoint is the worst in {100 * np.mean(last):.1f} % of samples, {how} "
                        f"(mean over {len(runs)} seed(s); the paper: 78 %; the share by waypoint is in "
                        "paper.json). The verdict is on the ordering, not the exact figure"}


def _follows_plan(analyses: dict[str, list[dict[str, Any]]]) -> dict[str, Any]:
    claim = "The generated trajectory follows whichever branch the plan names (Figure 5)"
    found = [a["conditioning"]["model"]["re-routed"] for a in analyses.get("stpf", []) if "conditioning" in a]
    if not found or found[0]["rate"] is None:
        return {"claim": claim, "verdict": "cannot tell here", "evidence": "no intersection runs"}
    rate = float(np.mean([f["rate"] for f in found]))
    upper = float(np.mean([f["ci95"][1] for f in found]))
    result = "holds" if rate >= FOLLOW_RATE else "does not hold" if upper < FOLLOW_RATE else "cannot tell here"
    return {"claim": claim, "verdict": result,
            "evidence": f"STPF takes the re-routed branch in {100 * rate:.1f} % of cases (mean over {len(found)} "
                        f"seed(s), {found[0]['samples']} cases each; upper 95 % bound {100 * upper:.1f} %); the rule: "
                        f"holds at >= {100 * FOLLOW_RATE:.0f} %"}


def claims(reports: dict[str, dict[str, Reports]], analyses: dict[str, dict[str, list[dict[str, Any]]]]
           ) -> list[dict[str, Any]]:
    """Each of the paper's claims with 'holds' / 'does not hold' / 'cannot tell here' and the numbers behind it,
    under the paper's selection (the prior's arg-max). A difference smaller than its noise
    (``report.difference``: the seeds' spread; with one seed each, the drive-level intervals' half width; with
    several seeds against one, the larger of the two) is a tie; ties alone give 'cannot tell here'."""
    out = []
    for name, where in ((TABLE1, "Table 1"), (TABLE2, "Table 2")):
        prior = reports.get(name, {}).get("prior", {})
        out.append(_compare_claim("Graph plans beat rasterized plans: STPF beats TridentNet on ADE_FULL, FDE, MDE "
                                  "and DAC_FULL", _stats(prior, "stpf"), _stats(prior, "tridentnet"),
                                  {**ERRORS, "dac_full": "better"}, where))
        out.append(_half_only(prior, where))
    prior1 = reports.get(TABLE1, {}).get("prior", {})
    out.append(_compare_claim("STPF beats STCPF (crossings as node features do not help)", _stats(prior1, "stpf"),
                              _stats(prior1, "stcpf"), ERRORS, "Table 1"))
    out.append(_compare_claim("STPF beats PF", _stats(prior1, "stpf"), _stats(prior1, "pf"), ERRORS, "Table 1"))
    out.append(_compare_claim("STCPF beats PF (road features lower the errors)", _stats(prior1, "stcpf"),
                              _stats(prior1, "pf"), ERRORS, "Table 1"))
    out.append(_worst_waypoint(analyses.get(TABLE1) or analyses.get(TABLE2, {}),
                               "Table 1" if analyses.get(TABLE1) else "Table 2"))
    out.append(_follows_plan(analyses.get(TABLE2, {})))
    base = reports.get(TABLE2, {}).get("prior", {})
    ablation = reports.get(ABLATIONS, {}).get("prior", {})
    out.append(_compare_claim("The raster baseline fails DAC because of IMU heading drift: with the true heading "
                              "its DAC_FULL is better", _stats(ablation, "tridentnet-true-heading"),
                              _stats(base, "tridentnet", seed0=True), {"dac_full": "better"}, "ablation",
                              ("tridentnet-true-heading", _base("tridentnet"))))
    out.append(_compare_claim("STPF needs its semantic map: without it (plan only) it is worse",
                              _stats(base, "stpf", seed0=True), _stats(ablation, "stpf-plan-only"),
                              {**ERRORS, "dac_full": "better"}, "ablation", (_base("stpf"), "stpf-plan-only")))
    out.append(_compare_claim("STPF needs its plan: without it (map only) it is worse",
                              _stats(base, "stpf", seed0=True), _stats(ablation, "stpf-map-only"), ERRORS,
                              "ablation", (_base("stpf"), "stpf-map-only")))
    out.append(_compare_claim("The plan graph is better turned by its matched OSM waypoint than by the GPS course",
                              _stats(base, "stpf", seed0=True), _stats(ablation, "stpf-gps-course"),
                              {**ERRORS, "dac_full": "better"}, "ablation", (_base("stpf"), "stpf-gps-course")))
    return out


def _ablation_table(specs: dict[str, Any], reports: dict[str, dict[str, Reports]]) -> str:
    spec = specs.get(ABLATIONS)
    if spec is None:
        return "(not run)"
    lines = []
    for selection in ("prior", "drivable"):
        rows: dict[str, list[dict[str, Any]]] = {}
        for label in spec["models"]:
            base = reports.get(TABLE2, {}).get(selection, {}).get(spec["base"][label], [])[:1]
            if base:
                rows.setdefault(f"base: {spec['base'][label]}", base)
            rows[label] = reports[ABLATIONS][selection][label]
        lines += [table(f"Ablations ({', '.join(spec['models'])}; each against its table-2 run of seed 0)", {}, rows,
                        selection, by_label=True), ""]
    return "\n".join(lines)


def _tables(specs: dict[str, Any], reports: dict[str, dict[str, Reports]], oracles: dict[str, Any]) -> list[str]:
    out = []
    for name, spec in specs.items():
        if name == ABLATIONS:
            continue
        for selection in ("prior", "drivable"):
            out += [table(name, spec.get("paper", {}), reports[name][selection], selection, oracles.get(name)), ""]
    return out


def _files(specs: dict[str, Any]) -> list[str]:
    return [f"```yaml\n# {name}.yaml\n{yaml.safe_dump(spec, sort_keys=False)}```" for name, spec in specs.items()]


def write_report(root: Path, specs: dict[str, Any], reports: dict[str, dict[str, Reports]],
                 analyses: dict[str, dict[str, list[dict[str, Any]]]], oracles: dict[str, Any],
                 figures: dict[str, Any], table3: dict[str, Any], *, seeds: int, quick: bool, wall_s: float,
                 folders: dict[tuple[str, str, int], tuple[Path, Path]], report_only: bool = False) -> None:
    note = " (--quick: not numbers to keep)" if quick else ""
    intro = (f"Every finished run in this folder, whichever invocation made it{note}: the runs column counts a model's "
             f"seeds (the study asks for {seeds}); each cell: mean ± standard deviation over seeds "
             "[the mean of the drive-level 95 % intervals]. The oracle row: the ground truth re-driven with "
             "another lateral-wander draw (the floor no model can be expected to beat).")
    tables = _tables(specs, reports, oracles)
    write_text(root / "paper.md", "\n".join(["# The paper's study", "", intro, "The experiment files, as run:", "",
                                             *_files(specs), "", *tables, table3["markdown"], ""]),
               force=True, what="the study's tables")
    judged = claims(reports, analyses)
    wall = _wall(folders)
    write_json(root / "paper.json", {
        "seeds": seeds, "quick": quick, "experiments": specs,
        "reports": {name: {s: {label: [r["results"] for r in runs] for label, runs in by.items()}
                           for s, by in sel.items()} for name, sel in reports.items()},
        "analyses": analyses, "oracle": oracles, "figures": figures, "claims": judged, "table3": table3["measured"],
        "wall": wall, "commit": _commit(), "version": __version__}, force=True, allow_nan=True)
    conditioning = {next(iter(reports[TABLE2]["prior"][label][0]["results"])): runs  # by model name
                    for label, runs in analyses.get(TABLE2, {}).items()}
    lines = ["# TridentNetV2, the paper's study: report", "",
             f"Command: `tridentnet experiment paper --out {root}{' --quick' if quick else ''} --seeds {seeds}` (it "
             "resumes run by run; this report is made from every run finished so far"
             f"{', by --report-only' if report_only else ''}). Code: tridentnet {__version__}, commit {_commit()}. "
             f"Machine: {table3['measured']['device']}, {platform.system()}. This invocation's wall time"
             f"{' (the report alone)' if report_only else ''}: {wall_s / 60:.1f} min; the runs' training time as "
             f"recorded: {wall['train_h']:.1f} h over {wall['recorded']} of {wall['runs']} runs (runs trained "
             "before the study kept time have none).", "",
             "## What simulated data changes", "", SIMULATED, "", "## Tables 1 and 2", "", intro, "", *tables,
             table3["markdown"], "", "## Plan conditioning (Figure 5's claim, measured)", "",
             "On intersection test samples 2-20 m before a junction, the plan is re-routed through each other "
             "branch the junction offers (the route to the junction, then the straightest legal way along the "
             "branch; U-turns and branches shorter than 30 m left out) and rebuilt by the generator's own code; a "
             "trajectory takes the branch whose road its end (30 m ahead) is nearest. Selection: the prior's "
             "arg-max. Each cell: the rate (mean ± sd over seeds), the cases per seed and the mean drive-level "
             "95 % interval.", "", conditioning_table(conditioning), "",
             "![Figure 5](figure5.png)" if (root / "figure5.png").is_file() else "(no test sample before a junction)",
             "", "Figure 5 (rule: of the cases whose junction offers the most of a left, a straight and a right "
             "branch, the one whose junction is nearest 12 m ahead): " + _figure5_caption(figures.get("figure5")), "",
             "## Figure 4: DAC failures", "",
             "![Figure 4](figure4.png)" if (root / "figure4.png").is_file() else "(no DAC failures)", "",
             "Rule: each model's test samples whose trajectory (the prior's arg-max) has the most waypoints on "
             "sidewalk or vegetation, ties by the larger ADE; both models drawn on every panel. Test rows drawn: "
             + _figure4_caption(figures.get("figure4")), "", "## Ablations", "", _ablation_table(specs, reports),
             "## The paper's claims", "", "| claim | verdict | evidence |", "|---|---|---|"]
    lines += [f"| {c['claim']} | **{c['verdict']}** | {c['evidence']} |" for c in judged]
    lines += ["", "Rule: a difference smaller than its noise (the seeds' spread of the difference; with one seed "
              "each, half the mean width of the two drive-level intervals; with several seeds against one, the "
              "larger of the two, the one seed taken to spread as the others do) is a tie; a column without a "
              "drive-level interval (ADE_HALF and DAC_HALF of an evaluation made before they had one) is not "
              "judged with one seed; a claim holds when every column it names comes out its way, does not hold "
              "when one comes out the other way, and cannot be told when the only misses are ties or columns not "
              "judged.", "", "## The experiment files, as run", "",
              *_files(specs), ""]
    write_text(root / "REPORT.md", "\n".join(lines), force=True, what="the study's report")


def _wall(folders: dict[tuple[str, str, int], tuple[Path, Path]]) -> dict[str, Any]:
    recorded = [read_json(run / "wall.json", "wall time") for run, _ in folders.values()
                if (run / "wall.json").is_file()]
    return {"runs": len(folders), "recorded": len(recorded),
            "train_h": sum(r.get("train_s", 0.0) for r in recorded) / 3600}


def _figure5_caption(shown: dict[str, Any] | None) -> str:
    """Figure 5's case in words: the test row, the junction's distance, and where each plan's trajectory ends."""
    if not shown:
        return "none drawn."
    ends = "; ".join(f"{plan} ({x:.1f}, {y:.1f})" for plan, (x, y) in zip(shown["plans"], shown["ends_ego"],
                                                                           strict=True))
    return (f"test row {shown['case']}, the junction {shown['ahead_m']:.1f} m ahead; where the trajectory generated "
            f"under each plan ends, in metres in the ego frame (x forward, y left): {ends}.")


def _figure4_caption(shown: dict[str, list[int]] | None) -> str:
    """Figure 4's rows in words: each model's test rows, in the order drawn."""
    if not shown:
        return "none."
    return "; ".join(f"{model}: {', '.join(str(r) for r in rows)}" for model, rows in shown.items()) + "."
