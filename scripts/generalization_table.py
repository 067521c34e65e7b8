"""The README's generalization tables from the evaluation JSONs in docs/results/ (python scripts/generalization_table.py).

Prints one summary table per CR (families as columns, Mean AUC / FCR and rejected moves per cell), the learned policy's
margins, and with ``--family NAME`` that family's full table (both CRs, accuracy, surface coverage, collisions,
ms / step), and with ``--family NAME --plot`` its curves.png. A policy without a JSON in a family's folder shows as
"–".
"""

from __future__ import annotations

import argparse
import json
import os
import sys

ROOT = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "docs", "results")
FAMILIES = {  # name -> (results folder, views)
    "houses-test": ("houses-test_30", 30),
    "structures-test": ("structures-test_30", 30),
    "zeroad-test": ("zeroad-test_30", 30),
    "houses-messy": ("houses-messy_30", 30),
    "shapes-test": ("shapes-test_20", 20),
}
POLICIES = {  # JSON stem -> label; the learned policy and the oracles last
    "random": "random",
    "random_hemisphere": "random hemisphere (safe radius)",
    "uniform_hemisphere": "uniform hemisphere (safe radius)",
    "random_hemisphere_r9": "random hemisphere (r = 9 m, the paper's)",
    "uniform_hemisphere_r9": "uniform hemisphere (r = 9 m, the paper's)",
    "orbit": "orbit",
    "info_gain": "info gain, occlusion-aware",
    "info_gain_unobserved": "info gain, unobserved",
    "houses_only": "learned on houses only (runs 6 + 7, shipped five before)",
    "mixture_45": "learned, 45° steps (shipped four before)",
    "arcs_90": "learned, 90° arcs, coverage reward (shipped three before)",
    "remaining": "learned, remaining-coverage reward (shipped two before)",
    "soup": "learned, a soup of remaining-coverage fine-tunes (shipped before)",
    "nbv_houses": "learned (`checkpoints/nbv_houses.pt`, the soup's output layer tuned by evolution strategies)",
    "greedy": "greedy (oracle: uses the ground truth)",
    "greedy_orbit": "greedy over the shipped policy's moves (oracle: its 90° arcs)",
}
LEARNED, ORACLE, ORACLE_OWN_MOVES = "nbv_houses", "greedy", "greedy_orbit"
# learned policies that are not the shipped one: never a "non-learned" planner
OTHER_LEARNED = ("houses_only", "mixture_45", "arcs_90", "remaining", "soup")


def load(family: str) -> dict[str, dict]:
    folder = os.path.join(ROOT, FAMILIES[family][0])
    out = {}
    for stem in POLICIES:
        path = os.path.join(folder, stem + ".json")
        if os.path.isfile(path):
            with open(path) as f:
                out[stem] = json.load(f)
    return out


def _pct(x: float) -> str:
    return f"{100 * x:.2f}"


def summary(scan: bool) -> str:
    auc, fcr = ("scan_auc", "scan_final_coverage") if scan else ("auc", "final_coverage")
    data = {f: load(f) for f in FAMILIES}
    head = "| policy | " + " | ".join(f"{f} ({v} views)" for f, (_, v) in FAMILIES.items()) + " |"
    lines = [head, "| --- " * (len(FAMILIES) + 1) + "|"]
    for stem, label in POLICIES.items():
        cells = []
        for f in FAMILIES:
            r = data[f].get(stem)
            cells.append("–" if r is None else
                         f"{_pct(r['mean'][auc])} / {_pct(r['mean'][fcr])} ({r['mean']['collisions']:.2f})")
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def margins(scan: bool = True) -> str:
    """Per family: the learned policy's Mean AUC minus the best non-learned planner's, minus greedy's and minus
    greedy's over the policy's own moves."""
    auc = "scan_auc" if scan else "auc"
    rows = ["| family | best non-learned (Mean AUC) | learned − best non-learned | learned − greedy | "
            "learned − greedy over its moves |", "| --- | --- | --- | --- | --- |"]
    for f in FAMILIES:
        d = load(f)
        if LEARNED not in d:
            continue
        planners = {k: v["mean"][auc] for k, v in d.items()
                    if k not in (LEARNED, ORACLE, ORACLE_OWN_MOVES, *OTHER_LEARNED)}
        best = max(planners, key=planners.get)
        ours = d[LEARNED]["mean"][auc]
        gaps = [f"{100 * (ours - d[o]['mean'][auc]):+.2f}" if o in d else "–" for o in (ORACLE, ORACLE_OWN_MOVES)]
        rows.append(f"| {f} | {POLICIES[best]}: {_pct(planners[best])} | {100 * (ours - planners[best]):+.2f} | "
                    f"{' | '.join(gaps)} |")
    return "\n".join(rows)


def family_table(family: str) -> str:
    d = load(family)
    lines = ["| policy | Mean AUC ↑ | FCR ↑ | Mean AUC, scan ↑ | FCR, scan ↑ | Acc. (cm) ↓ | surface cov. ↑ | "
             "collisions / ep | ms / step |", "| --- " * 9 + "|"]
    for stem, r in d.items():
        m = r["mean"]
        acc = "–" if m.get("accuracy_cm") is None else f"{m['accuracy_cm']:.2f}"
        ms = r.get("ms_per_step")
        lines.append(f"| {POLICIES[stem]} | {_pct(m['auc'])} % | {_pct(m['final_coverage'])} % | "
                     f"{_pct(m['scan_auc'])} % | {_pct(m['scan_final_coverage'])} % | {acc} | "
                     f"{_pct(m['surface_coverage'])} % | {m['collisions']:.2f} | "
                     f"{'–' if ms is None else f'{ms:.0f}'} |")
    return "\n".join(lines)


def plot_family(family: str) -> str:
    """Write the family's coverage-vs-views curves of every policy with a JSON to its folder's curves.png."""
    from gennbv_warp.evaluate import load_curves, plot_curves

    folder, views = FAMILIES[family]
    curves, scans = {}, {}
    for stem in load(family):
        label = POLICIES[stem].replace("`", "")
        _, curves[label], scans[label] = load_curves(os.path.join(ROOT, folder, stem + ".json"))
    path = os.path.join(ROOT, folder, "curves.png")
    plot_curves(curves, path, title=f"{family}, {views} views", scan_curves=scans)
    return path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--family", choices=list(FAMILIES), help="print this family's full table instead")
    ap.add_argument("--plot", action="store_true", help="with --family: write its curves.png from the JSONs instead")
    args = ap.parse_args(argv)
    if args.plot and not args.family:
        print(f"{ap.prog}: error: --plot needs --family NAME (one of {', '.join(FAMILIES)})", file=sys.stderr)
        return 2
    if args.plot:
        print(f"wrote {plot_family(args.family)}")
        return 0
    if args.family:
        print(family_table(args.family))
        return 0
    print("Scanned CR, Mean AUC / FCR (%) and rejected moves per episode:\n")
    print(summary(scan=True))
    print("\nOccupancy CR:\n")
    print(summary(scan=False))
    print("\nMargins (scanned CR, Mean AUC points):\n")
    print(margins())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
