"""Where a surrogate's largest test errors lie, and whether its ensemble saw them coming.

    .venv/bin/python scripts/worst_test_runs.py MODEL_DIR [MODEL_DIR ...] [--campaign test_cube_full] [--top 5]

For each model: the largest relative errors of target motion over the test campaign (one row per run at the
middle depth, with the run's Table I parameters), the error's profile over depth, and the ensemble's spread of
``log(U / delta)`` at each of those runs with its rank among the campaign's runs (a large error at a small spread:
the ensemble is confidently wrong there). The active-learning study's models are under
runs/models/active_learning/ (``scripts/active_learning.py`` trains them; not committed).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from surrogate.dataset import TARGETS
from surrogate.evaluate import predictions
from surrogate.model import Surrogate
from surrogate.pipeline import load_tables

INPUTS = ("skin_thickness_mm", "skin_modulus_mpa", "target_modulus_mpa", "target_diameter_mm", "target_depth_mm", "offset_mm")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("models", nargs="+", type=Path, help="model directories (or their parent holding model/)")
    ap.add_argument("--campaign", default="test_cube_full")
    ap.add_argument("--top", type=int, default=5)
    ap.add_argument("--root", type=Path, default=Path("runs/campaigns"))
    args = ap.parse_args()
    table = load_tables([args.campaign], args.root)[args.campaign]
    table = table[table["status"] == "ok"].reset_index(drop=True)
    for path in args.models:
        model = Surrogate.load(path / "model" if (path / "model").is_dir() else path)
        rows = predictions(model, table)
        print(f"{path}: max {100 * rows['rel_error'].max():.3f} % over {len(rows)} rows; by depth (%):")
        print((100 * rows.groupby("indentation_mm")["rel_error"].agg(["median", "max"])).round(3).T.to_string())
        depths = np.unique(table["indentation_mm"])
        mid = table[np.isclose(table["indentation_mm"], depths[len(depths) // 2])].reset_index(drop=True)
        X, _ = model._features({c: mid[c].to_numpy() for c in mid.columns})
        spread = model.members(X)[:, :, TARGETS.index("log_motion_per_mm")].std(axis=0, ddof=1)
        err = predictions(model, mid)["rel_error"].to_numpy()
        print(f"at {depths[len(depths) // 2]:g} mm: spread median {np.median(spread):.4f}, p95 {np.quantile(spread, 0.95):.4f}")
        for i in np.argsort(err)[::-1][: args.top]:
            rank = int((spread > spread[i]).sum()) + 1
            inputs = ", ".join(f"{c} {mid[c][i]:.3g}" for c in INPUTS)
            print(f"  error {100 * err[i]:.2f} %, spread {spread[i]:.4f} (rank {rank} of {len(spread)}): {inputs}")


if __name__ == "__main__":
    main()
