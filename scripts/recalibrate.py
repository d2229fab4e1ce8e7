"""Recompute a saved model's split-conformal quantiles on its own calibration runs (weights untouched).

    .venv/bin/python scripts/recalibrate.py [--model surrogate/champion]

For a model trained before a change of the calibration (``surrogate.train.calibrate``): the calibration runs
are the same ones training set aside (the split is drawn as the training drew it: its seed, campaigns and fit-only campaigns,
whose data hash must match), so nothing the model was fitted or tuned on enters, and the test campaigns stay
unseen. The model directory is rewritten in place (``surrogate.json`` atomically).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from surrogate.model import Surrogate
from surrogate.pipeline import training_split
from surrogate.train import calibrate


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--model", default="surrogate/champion", help="a saved surrogate directory (default the shipped champion)")
    ap.add_argument("--root", default=str(Path("runs") / "campaigns"))
    args = ap.parse_args()
    model = Surrogate.load(args.model)
    _, data, (_, _, ca) = training_split(model, Path(args.root))
    if data.data_hash != model.meta["data_hash"]:
        raise SystemExit(f"--model: trained on data {model.meta['data_hash']}, the campaigns now hold {data.data_hash}")
    metrics = model.meta.pop("test_metrics", None)
    calibrate(model, data, ca, float(model.meta["level"]))
    model.save(args.model)
    if metrics is not None:
        model.meta["test_metrics"] = metrics
    print(f"recalibrated {args.model} on {model.meta['calibration_rows']} calibration rows; bands {model.meta['conformal_bands_mm']} mm")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
