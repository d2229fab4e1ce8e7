"""``targetmotion train`` and ``targetmotion evaluate``: the surrogate from campaigns, tracked in MLflow."""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path
from typing import Any

from fem.io import atomic_write_text, dumps_json

logger = logging.getLogger(__name__)

ROOT = Path("runs") / "campaigns"
TRAIN = ("train_cube_full", "train_cube_partial", "train_hemisphere")
TEST = ("test_cube_full", "test_cube_partial", "test_hemisphere")


def _tables(names: list[str], root: Path, required: bool = True) -> dict[str, Any]:
    from sampling.campaign import load_table
    from sampling.store import ResultStore

    tables = {}
    for name in names:
        store = ResultStore(root / name)
        if store.manifest() is None:
            if required:
                raise ValueError(f"--campaign: no campaign {name!r} under {root}")
            logger.warning("campaign %s not found under %s; left out", name, root)
            continue
        tables[name] = load_table(store)
    if not tables:
        raise ValueError(f"--campaign: none of {', '.join(names)} exists under {root}")
    return tables


def _report(m: dict, out: str | None, as_json: bool) -> None:
    if as_json:
        print(dumps_json(m))
        return
    rows = [("overall", m["overall"])] + list(m["per_case"].items())
    print(f"{'case':22s} {'runs':>5s} {'median':>8s} {'p95':>8s} {'max':>8s} {'p95 mm':>8s} {'cover90':>8s}")
    for name, s in rows:
        print(f"{name:22s} {s['runs']:5d} {100 * s['median_rel_error']:7.2f}% {100 * s['p95_rel_error']:7.2f}% "
              f"{100 * s['max_rel_error']:7.2f}% {s['p95_abs_error_mm']:8.4f} {100 * s['coverage_90']:7.1f}%")
    if out:
        print(f"metrics and figures: {out}")


def _train(args: argparse.Namespace) -> int:
    from surrogate.dataset import from_tables
    from surrogate.evaluate import evaluate, figures
    from surrogate.registry import log_training
    from surrogate.train import TrainConfig, train

    root = Path(args.root)
    train_tables = _tables(args.campaign or list(TRAIN), root, required=bool(args.campaign))
    test_tables = _tables(args.test_campaign or list(TEST), root, required=bool(args.test_campaign))
    overlap = set(train_tables) & set(test_tables)
    if overlap:
        raise ValueError(f"--test-campaign: {', '.join(sorted(overlap))} is also a training campaign")
    data = from_tables(list(train_tables.values()), list(train_tables))
    cfg = TrainConfig(members=args.members, width=args.width, depth=args.depth, max_epochs=args.epochs, seed=args.seed,
                      patience=args.patience, threads=args.threads)
    model, history = train(data, cfg)
    out = Path(args.out)
    model.save(out / "model")
    m, pred = evaluate(model, test_tables)
    figs = figures(pred, out / "figures")
    atomic_write_text(out / "test_metrics.json", json.dumps(m, indent=1))
    info = {}
    if not args.no_mlflow:
        from surrogate.registry import registered_champion

        champion = registered_champion()
        # The champion is judged on the same test campaigns as the new model.
        current = None if champion is None else evaluate(champion, test_tables)[0]["overall"]["p95_rel_error"]
        info = log_training(model, out / "model", history, m, figs, args.seed, promote=not args.no_promote, champion_score=current)
    if args.json:
        print(dumps_json({"model": str(out / "model"), "epochs": history["epochs"], "train_s": history["train_s"],
                          "test": m["overall"], "per_case": m["per_case"], "mlflow": info}))
    else:
        print(f"trained on {data.n_runs} runs ({', '.join(train_tables)}) in {history['train_s']:.0f} s, "
              f"{history['epochs']} epochs; model {out / 'model'}")
        if info:
            print(f"MLflow run {info['run_id']}, {info['version']=}, promoted to champion: {info['promoted']}")
        _report(m, str(out), False)
    return 0


def _evaluate(args: argparse.Namespace) -> int:
    from surrogate.evaluate import evaluate, figures
    from surrogate.registry import load

    model = load(args.model)
    tables = _tables(args.campaign or list(TEST), Path(args.root), required=bool(args.campaign))
    m, pred = evaluate(model, tables)
    if args.out:
        figures(pred, Path(args.out))
        atomic_write_text(Path(args.out) / "test_metrics.json", json.dumps(m, indent=1))
    _report(m, args.out, args.json)
    return 0


def register(subparsers: Any) -> None:
    tr = subparsers.add_parser("train", help="train the surrogate on FE campaigns (MLflow run, registry)")
    tr.add_argument("--campaign", action="append", help=f"training campaign (repeatable; default {', '.join(TRAIN)})")
    tr.add_argument("--test-campaign", action="append", help=f"test campaign (repeatable; default {', '.join(TEST)})")
    tr.add_argument("--root", default=str(ROOT))
    tr.add_argument("--out", default=str(Path("runs") / "models" / "latest"))
    tr.add_argument("--members", type=int, default=5)
    tr.add_argument("--width", type=int, default=128)
    tr.add_argument("--depth", type=int, default=3)
    tr.add_argument("--epochs", type=int, default=2500)
    tr.add_argument("--patience", type=int, default=200)
    tr.add_argument("--seed", type=int, default=0)
    tr.add_argument("--threads", type=int, default=0)
    tr.add_argument("--no-mlflow", action="store_true")
    tr.add_argument("--no-promote", action="store_true", help="register the model but never move the champion alias")
    tr.add_argument("--json", action="store_true")
    tr.set_defaults(func=_train)
    ev = subparsers.add_parser("evaluate", help="accuracy and coverage of a surrogate on test campaigns")
    ev.add_argument("--model", default="champion", help="'champion' (registry alias, else the committed copy) or a model directory")
    ev.add_argument("--campaign", action="append", help=f"test campaign (repeatable; default {', '.join(TEST)})")
    ev.add_argument("--root", default=str(ROOT))
    ev.add_argument("--out", default=None, help="write metrics and figures here")
    ev.add_argument("--json", action="store_true")
    ev.set_defaults(func=_evaluate)
