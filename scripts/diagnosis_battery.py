"""The diagnosis against hidden effects: 5 effects x 3 seeds, 5 null seeds, one effect outside the library;
with ``--pairs``, 3 pairs of effects x 3 seeds and the bonded indentor on the cube x 3 seeds.

    python scripts/diagnosis_battery.py [--pairs] [--cache DIR] [--truth-cache DIR] [--out runs/reports/diagnose] [--truths-only]

Writes battery.json (every case and the scores) and battery.md (``--pairs``: pairs.json and pairs.md); the FE runs go to the two result stores
(the diagnosis's shared by all cases; the truth's per seed). The same battery runs as a slow test, from a copy
of the committed truth store (``runs/cache/truth``, which ``--truths-only`` regenerates: the FE runs behind the
battery's measurement files and the rupture story's, about 11 min on 2 cores) and an empty diagnosis store.
"""

from __future__ import annotations

import argparse
import json
import logging
import time
from pathlib import Path

from fem.io import atomic_write_text, dumps_json
from sampling.store import ResultStore
from validation.battery import TRUTH_STORE, bonded_cases, cases, pair_cases, run_battery, run_truths


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cache", default="runs/cache/diagnose")
    ap.add_argument("--truth-cache", default=str(TRUTH_STORE), help="run from the repository's root")
    ap.add_argument("--out", default="runs/reports/diagnose")
    ap.add_argument("--truths-only", action="store_true", help="only run the truths' FE runs missing from --truth-cache")
    ap.add_argument("--pairs", action="store_true", help="the pair and bonded batteries instead of the single-effect one")
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    t0 = time.perf_counter()
    if args.truths_only:
        ran = run_truths(args.truth_cache)
        ResultStore(args.truth_cache).compact()  # one table to commit
        print(f"{ran} truth runs added to {args.truth_cache} in {time.perf_counter() - t0:.0f} s")
        return

    def log(r: dict) -> None:
        print(f"{str(r['hidden']):20} {r['kind']:6} seed {r['seed']:3} {r['library']:18} -> {r['outcome']:15} {','.join(r['ranking'][:2]):40} "
              f"held-out x{(r['heldout_ratio'] or float('nan')):.2f}  selected {'+'.join(r['selected']) or '-'}  worst {r['worst_group']}  "
              f"({r['truth_s']:.0f} s truth, {r['diagnosis_s']:.0f} s diagnosis)", flush=True)

    selection = pair_cases() + bonded_cases() if args.pairs else cases()
    results, scores = run_battery(args.cache, args.truth_cache, selection, log=log)
    scores["total_s"] = time.perf_counter() - t0
    out = Path(args.out)
    if args.pairs:
        _write_pairs(out, results, scores)
        return
    atomic_write_text(out / "battery.json", dumps_json({"scores": scores, "cases": results}, indent=1) + "\n")
    lines = ["# Diagnosis against hidden effects", "", "`python scripts/diagnosis_battery.py`", "",
             "Held-out error ratio: after / before, leave-one-condition-out, of every fitted quantity (the motion and "
             "the indentor force) in units of its uncertainty (the ranking's score); beside it the motion's alone in mm.", "",
             "| hidden | seed | library | outcome | ranking | fitted (interval), truth | held-out error ratio | motion only (mm) | worst group |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in results:
        ratio = "" if r["heldout_ratio"] is None else f"{r['heldout_ratio']:.2f}"
        motion = "" if r["heldout_ratio_motion_mm"] is None else f"{r['heldout_ratio_motion_mm']:.2f}"
        fit = "" if r.get("interval") is None else f"{r['fitted']:.4g} ({r['interval'][0]:.4g}-{r['interval'][1]:.4g})"
        fit += "" if r.get("truth") is None else f", {r['truth']:g}" + ("" if r["covers_truth"] else " (not covered)")
        lines.append(f"| {r['hidden'] or '(none)'} | {r['seed']} | {r['library']} | {r['outcome']} | {', '.join(r['ranking'][:3])} | "
                     f"{fit} | {ratio} | {motion} | {r['worst_group'] or ''} |")
    lines += ["", "```", json.dumps(scores, indent=1), "```", ""]
    atomic_write_text(out / "battery.md", "\n".join(lines))
    print(json.dumps(scores, indent=1))


def _write_pairs(out: Path, results: list, scores: dict) -> None:
    atomic_write_text(out / "pairs.json", dumps_json({"scores": scores, "cases": results}, indent=1) + "\n")
    lines = ["# Diagnosis against two hidden effects, and against a bonded indentor", "",
             "`python scripts/diagnosis_battery.py --pairs`", "",
             "Each selected effect with its fitted value (interval) and the hidden value; the held-out error (every fitted "
             "quantity in units of its uncertainty, leave-one-condition-out) after each step of the forward selection.", "",
             "| hidden | kind | seed | outcome | selected: fitted (interval), truth | held-out error: baseline -> steps | set / single best |",
             "|---|---|---|---|---|---|---|"]
    for r in results:
        fits = []
        for f in r["selected_fits"]:
            iv = "" if f["interval"] is None else f" ({_v(f['interval'][0])}-{_v(f['interval'][1])})"
            truth = "" if f["truth"] is None else f", {_v(f['truth'])}" + ("" if f["covers_truth"] else " (not covered)")
            fits.append(f"{f['effect']} {_v(f['fitted'])}{iv}{truth}")
        trail = " -> ".join([f"{r['baseline_heldout_rms_z']:.2f}"] + [f"{s['heldout_rms_z']:.2f} (+{s['added']})" for s in r["steps"] if s.get("added")])
        ratio = "" if r["set_vs_single_heldout"] is None else f"{r['set_vs_single_heldout']:.2f}"
        lines.append(f"| {r['hidden']} | {r['kind']} | {r['seed']} | {r['outcome']} | {'; '.join(fits)} | "
                     f"{trail} | {ratio} |")
    lines += ["", "Messages:", ""] + [f"- {r['hidden']} ({r['kind']}, seed {r['seed']}): {r['message']}" for r in results]
    lines += ["", "```", json.dumps(scores, indent=1), "```", ""]
    atomic_write_text(out / "pairs.md", "\n".join(lines))
    print(json.dumps(scores, indent=1))


def _v(x: object) -> str:
    """A value for the table (an unlimited Coulomb coefficient is the bonded law)."""
    return "-" if x is None else f"{x:.4g}" if isinstance(x, (int, float)) else "bonded" if x == "inf" else str(x)


if __name__ == "__main__":
    main()
