"""The neural surrogate against its baselines on the committed test campaigns, in one table (issue 5).

    OPENBLAS_NUM_THREADS=1 .venv/bin/python scripts/compare_baselines.py [--model surrogate/champion]
        [--gp-rows 2000] [--gp-steps 4] [--degree 3] [--out runs/reports/surrogate]

The Gaussian process (scikit-learn, ARD RBF + noise) and the polynomial ridge model are fitted on the same
training campaigns as the model (its ``campaigns``), with the same features and targets; all three are
scored with the same metrics on the same test campaigns: relative error of target motion (median, p95,
max; absolute mm too), per case and overall, and the fit and prediction times. The exact GP is O(n^3):
it sees at most ``--gp-rows`` rows (whole runs, each thinned to ``--gp-steps`` load steps). Beside them, the
FE discretisation error of the production mesh from the mesh-convergence study. Writes
``baselines.csv`` and ``baselines.md``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import pandas as pd

from fem.io import atomic_write_text
from surrogate.baselines import GPBaseline, PolynomialBaseline
from surrogate.cli import TEST
from surrogate.dataset import TARGETS, feature_frame, from_tables
from surrogate.evaluate import case_names
from surrogate.model import Surrogate
from surrogate.pipeline import load_tables

ROOT = Path("runs") / "campaigns"


def scores(name: str, motion: np.ndarray, df: pd.DataFrame, fit_s: float, predict_s: float) -> list[dict]:
    fe = df["target_motion_mm"].to_numpy()
    err = np.abs(motion - fe)
    rel = err / fe
    rows = []
    cases = case_names(df).to_numpy()
    for case in ["overall", *sorted(set(cases))]:
        m = np.ones(len(df), bool) if case == "overall" else cases == case
        rows.append({"model": name, "case": case, "rows": int(m.sum()), "median_rel_error": float(np.median(rel[m])),
                     "p95_rel_error": float(np.quantile(rel[m], 0.95)), "max_rel_error": float(rel[m].max()),
                     "p95_abs_error_mm": float(np.quantile(err[m], 0.95)), "max_abs_error_mm": float(err[m].max()),
                     "fit_s": fit_s, "predict_us_per_row": 1e6 * predict_s / len(df)})
    return rows


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--model", default="surrogate/champion", help="a saved surrogate directory (default the shipped champion)")
    ap.add_argument("--gp-rows", type=int, default=2000)
    ap.add_argument("--gp-steps", type=int, default=4)
    ap.add_argument("--degree", type=int, default=3)
    ap.add_argument("--out", default=str(Path("runs") / "reports" / "surrogate"))
    args = ap.parse_args()
    model = Surrogate.load(args.model)
    train = from_tables(list(load_tables(list(model.meta["campaigns"]), ROOT).values()), list(model.meta["campaigns"]),
                        features=model.features)
    test_tables = load_tables(list(TEST), ROOT, required=False)
    df = pd.concat(list(test_tables.values()), ignore_index=True)
    df = df[df["status"] == "ok"].reset_index(drop=True)
    X = feature_frame(df)[list(model.features)].to_numpy()
    d = df["indentation_mm"].to_numpy()
    il = TARGETS.index("log_motion_per_mm")

    rows = []
    tic = time.perf_counter()
    p = model.predict_columns({c: df[c].to_numpy() for c in df.columns}, explain=False)
    rows += scores("neural ensemble (champion)", p.motion_mm, df, float(model.meta["history"]["train_s"]), time.perf_counter() - tic)

    tic = time.perf_counter()
    poly = PolynomialBaseline.fit(train, degree=args.degree)
    fit_s = time.perf_counter() - tic
    tic = time.perf_counter()
    mean, _ = poly.predict(X)
    rows += scores(f"polynomial ridge (degree {args.degree})", np.exp(mean[:, il]) * d, df, fit_s, time.perf_counter() - tic)

    tic = time.perf_counter()
    gp = GPBaseline.fit(train, max_rows=args.gp_rows, steps_per_run=args.gp_steps)
    fit_s = time.perf_counter() - tic
    tic = time.perf_counter()
    mean, _ = gp.predict(X)
    rows += scores(f"Gaussian process ({args.gp_rows} rows)", np.exp(mean[:, il]) * d, df, fit_s, time.perf_counter() - tic)

    table = pd.DataFrame(rows)
    conv = json.loads((Path("runs") / "convergence" / "mesh_convergence.json").read_text())
    out = Path(args.out)
    atomic_write_text(out / "baselines.csv", table.to_csv(index=False))
    show = table.copy()
    for c in ("median_rel_error", "p95_rel_error", "max_rel_error"):
        show[c] = (100 * show[c]).map(lambda v: f"{v:.2f} %")
    text = ["# The neural surrogate against its baselines", "",
            f"Test campaigns {', '.join(test_tables)}; training data {', '.join(model.meta['campaigns'])} "
            f"({train.n_runs} runs). Command: `OPENBLAS_NUM_THREADS=1 .venv/bin/python scripts/compare_baselines.py`.", "",
            show.to_markdown(index=False, floatfmt=".4g"), "",
            f"FE discretisation error of the production mesh (mesh-convergence study of the baseline cube, "
            f"runs/convergence): target motion {100 * conv['P2_target_motion_mm']['production_rel_error']:+.3f} % from the "
            f"converged value ({conv['P2_target_motion_mm']['method']}), force {100 * conv['P2_force_n']['production_rel_error']:+.2f} %. "
            "A surrogate error well below the FE's own would be spurious precision; one far above it is the surrogate's.", ""]
    atomic_write_text(out / "baselines.md", "\n".join(text))
    print("\n".join(text))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
