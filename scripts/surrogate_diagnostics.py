"""Two checks behind the surrogate's calibration and active-learning rules, printed as tables.

    .venv/bin/python scripts/surrogate_diagnostics.py [--model surrogate/champion]
                                                      [--campaigns al_base al2_refine_r1 al2_refine_r2 al4_refine_r1 ...]

1. Coverage of the model's 90 % interval on its own calibration rows, per case and campaign (the partial
   support's positive and negative offsets), with the conformal cells per side of the indentor axis and with
   them removed (one quantile for both sides).
2. Where a campaign's points lie in the unit cube of its space: the fraction within a tenth of a face, per
   dimension (a space-filling design: about a fifth).
3. With ``--spread-model DIR`` (a model trained by ``scripts/active_learning.py --cases cube_full hemisphere``,
   e.g. ``runs/models/active_learning/al_cube_full_hemisphere_base_s0/model``): the median ensemble spread of
   ``log(U / delta)`` per case and depth over a Sobol' pool of each space it was trained on, the score the
   ``covering`` rule reduces over depth.
"""

from __future__ import annotations

import argparse
import copy
from pathlib import Path

import numpy as np
import pandas as pd

from sampling.campaign import load_table
from sampling.space import ParameterSpace
from sampling.store import ResultStore
from surrogate.evaluate import predictions
from surrogate.model import Surrogate
from surrogate.pipeline import training_split


def calibration_coverage(model: Surrogate, root: Path) -> pd.DataFrame:
    tables, data, (_, _, ca) = training_split(model, root)
    keys = set(np.unique(data.run[ca]))
    pooled = Surrogate(model.weights, {k: v for k, v in copy.deepcopy(model.meta).items() if k != "conformal_q_sides"})
    rows = []
    for label, m in (("per side", model), ("one quantile for both sides", pooled)):
        p = pd.concat([predictions(m, t).assign(campaign=n) for n, t in tables.items()], ignore_index=True)
        p = p[p["key"].isin(keys)]
        for (case, campaign), g in p.groupby(["case", "campaign"]):
            rows.append({"cells": label, "case": case, "campaign": campaign, "runs": g["key"].nunique(),
                         "coverage_90 (%)": round(100 * float(g["covered"].mean()), 1)})
    return pd.DataFrame(rows)


def near_faces(names: list[str], root: Path) -> pd.DataFrame:
    rows = []
    for name in names:
        store = ResultStore(root / name)
        manifest = store.manifest() or {}
        spaces = [ParameterSpace.from_dict(d["space"]) for d in manifest.get("designs", [])] or \
            [ParameterSpace.from_dict(manifest["space"])]
        space = spaces[0]
        t = load_table(store).drop_duplicates("key")
        unit = space.to_unit(t[list(space.names)].to_numpy(dtype=float))
        near = ((unit < 0.1) | (unit > 0.9)).mean(axis=0)
        rows.append({"campaign": name, "points": len(t), **{n: round(float(f), 2) for n, f in zip(space.names, near)}})
    return pd.DataFrame(rows)


def spread_by_depth(model: Surrogate, root: Path, depths: tuple[float, ...] = (0.3, 1.5, 3.15, 6.0)) -> pd.DataFrame:
    from scipy.stats import qmc

    from surrogate.active import disagreement, spaces_of

    rows = []
    for space in spaces_of([c for c in model.meta["campaigns"] if (ResultStore(root / c).manifest() or {}).get("space")], root):
        unit = qmc.Sobol(space.d, scramble=True, rng=0).random(1024)
        rows.append({"case": f"{space.base.geometry}_{space.base.support}",
                     **{f"{d:g} mm": round(float(np.median(disagreement(model, space, unit, [d]))), 4) for d in depths}})
    return pd.DataFrame(rows)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--model", default="surrogate/champion", help="a saved surrogate directory (default the shipped champion)")
    ap.add_argument("--root", default=str(Path("runs") / "campaigns"))
    ap.add_argument("--campaigns", nargs="+", default=["al_base", "al_random_r1", "al2_refine_r1", "al2_refine_r2",
                                                       "al4_refine_r1", "al4_refine_r2"])
    ap.add_argument("--spread-model", help="a model whose ensemble spread per case and depth is printed")
    args = ap.parse_args()
    root = Path(args.root)
    print("## Coverage of the 90 % interval on the model's calibration rows\n")
    print(calibration_coverage(Surrogate.load(args.model), root).to_markdown(index=False))
    print("\n## Fraction of each campaign's points within a tenth of a face of the unit cube\n")
    print(near_faces(args.campaigns, root).to_markdown(index=False))
    if args.spread_model:
        print(f"\n## Median ensemble spread of log(U / delta) per case and depth ({args.spread_model})\n")
        print(spread_by_depth(Surrogate.load(args.spread_model), root).to_markdown(index=False))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
