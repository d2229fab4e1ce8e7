"""False-alarm rates of ``compare``'s tests when the data come from the model itself (the null case).

Measurement files are made from the coarse FE model's curves of the three cases at 2, 4 and 6 mm with
n = 3 repeats and Gaussian noise of 4 µm; over ``--seeds`` noise draws the script counts how often the
lack-of-fit test and the group ranking call the model wrong at the 5 % level. Writes
``runs/reports/compare/calibration.json``.

    python scripts/compare_calibration.py [--seeds 1000]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pandas as pd

from fem.io import atomic_write_text, dumps_json
from fem.params import DEFAULT_TARGET_DEPTH_MM, ModelConfig, PhantomParams
from validation.compare import compare
from validation.predict import Predictor

OUT = Path("runs/reports/compare/calibration.json")
CASES = (("cube", "full"), ("cube", "partial"), ("hemisphere", "full"))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=1000)
    ap.add_argument("--noise-mm", type=float, default=0.004)
    args = ap.parse_args()
    pred = Predictor(config=ModelConfig(mesh_refinement=0.5), kind="fe")
    curves = {}
    for geo, sup in CASES:
        params = PhantomParams(geometry=geo, support=sup, target_depth_mm=DEFAULT_TARGET_DEPTH_MM[geo])
        curves[(geo, sup)] = pred.curve(params, [6.0])[0]
    lof = groups = 0
    for seed in range(args.seeds):
        rng = np.random.default_rng(seed)
        rows = [{"condition": f"{g}-{s}-{d:g}", "geometry": g, "support": s, "indentation_mm": d, "repeat": k,
                 "target_motion_mm": float(c.at(np.array([d]))[0]) + rng.normal(0.0, args.noise_mm)}
                for (g, s), c in curves.items() for d in (2.0, 4.0, 6.0) for k in (1, 2, 3)]
        result = compare(pd.DataFrame(rows), pred)
        lof += bool(result.overall["lack_of_fit"]["significant"])
        groups += not result.failing.empty
    doc = {"seeds": args.seeds, "noise_mm": args.noise_mm, "level": 0.05,
           "lack_of_fit_false_alarms": lof / args.seeds, "group_false_alarms": groups / args.seeds}
    atomic_write_text(OUT, dumps_json(doc, indent=1) + "\n")
    print(doc)


if __name__ == "__main__":
    main()
