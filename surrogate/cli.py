"""``targetmotion train`` and ``targetmotion evaluate``: the surrogate from campaigns, tracked in MLflow."""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path
from typing import Any

from fem.io import atomic_write_text, dumps_json
from fem.paths import home_path

logger = logging.getLogger(__name__)

TRAIN = ("train_cube_full", "train_cube_partial", "train_hemisphere", "train_cube_partial_neg", "train_hemisphere_neg")
TEST = ("test_cube_full", "test_cube_partial", "test_hemisphere")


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
    from surrogate.pipeline import fit_only_of, load_tables, train_evaluate_log
    from surrogate.train import TrainConfig

    root = Path(args.root)
    train_tables = load_tables(args.campaign or list(TRAIN), root, required=bool(args.campaign))
    test_tables = load_tables(args.test_campaign or list(TEST), root, required=bool(args.test_campaign))
    cfg = TrainConfig(members=args.members, width=args.width, depth=args.depth, max_epochs=args.epochs, seed=args.seed,
                      patience=args.patience, threads=args.threads, lr=args.lr, batch=args.batch, split_seed=args.split_seed,
                      bootstrap=args.bootstrap)
    r = train_evaluate_log(train_tables, test_tables, cfg, Path(args.out), mlflow=not args.no_mlflow, promote=not args.no_promote,
                           fit_only=fit_only_of(list(train_tables), root, args.fit_only or ()), progress=not args.json)
    m, history, info = r["metrics"], r["history"], r["mlflow"]
    if args.json:
        print(dumps_json({"model": str(r["model_dir"]), "epochs": history["epochs"], "train_s": history["train_s"],
                          "test": m["overall"], "per_case": m["per_case"], "mlflow": info}))
    else:
        print(f"trained on {r['n_runs']} runs ({', '.join(train_tables)}) in {history['train_s']:.0f} s, "
              f"{history['epochs']} epochs; model {r['model_dir']}")
        if info:
            print(f"MLflow run {info['run_id']}, version {info['version']}, promoted to champion: {info['promoted']}")
        _report(m, str(args.out), False)
    return 0


def _evaluate(args: argparse.Namespace) -> int:
    from surrogate.evaluate import evaluate, figures
    from surrogate.pipeline import load_tables
    from surrogate.registry import load

    model = load(args.model)
    tables = load_tables(args.campaign or list(TEST), Path(args.root), required=bool(args.campaign))
    m, pred = evaluate(model, tables)
    if args.out:
        figures(pred, Path(args.out))
        atomic_write_text(Path(args.out) / "test_metrics.json", json.dumps(m, indent=1))
    _report(m, args.out, args.json)
    return 0


def register(subparsers: Any) -> None:
    from sampling.cli import root_flag as _root_flag

    tr = subparsers.add_parser("train", help="train the surrogate on FE campaigns (MLflow run, registry)")
    tr.add_argument("--campaign", action="append", metavar="NAME", help=f"training campaign (repeatable; default {', '.join(TRAIN)})")
    tr.add_argument("--test-campaign", action="append", metavar="NAME", help=f"test campaign (repeatable; default {', '.join(TEST)})")
    _root_flag(tr)
    tr.add_argument("--out", default=str(home_path("models", "latest")), metavar="DIR",
                    help="where the trained model is saved (default models/latest in the state home)")
    tr.add_argument("--members", type=int, default=5, metavar="N", help="networks in the ensemble (default 5)")
    tr.add_argument("--width", type=int, default=128, metavar="N", help="units per hidden layer (default 128)")
    tr.add_argument("--depth", type=int, default=3, metavar="N", help="hidden layers (default 3)")
    tr.add_argument("--epochs", type=int, default=2500, metavar="N", help="most epochs (default 2500)")
    tr.add_argument("--patience", type=int, default=200, metavar="N",
                    help="stop after this many epochs without a better validation loss (default 200)")
    tr.add_argument("--lr", type=float, default=3e-3, help="AdamW learning rate (halved on validation plateaus; default 0.003)")
    tr.add_argument("--batch", type=int, default=512, metavar="N", help="rows per minibatch (default 512)")
    tr.add_argument("--seed", type=int, default=0, help="seed of the initialisation and data order (default 0)")
    tr.add_argument("--split-seed", type=int, default=None, help="seed of the split by run (default: --seed)")
    tr.add_argument("--fit-only", action="append", metavar="CAMPAIGN",
                    help="a training campaign whose runs are only fitted, never validate or calibrate (repeatable; "
                         "refinements, picked by a model, always are)")
    tr.add_argument("--bootstrap", action="store_true", help="each member fits its own bootstrap resample of the training runs "
                    "(bagging: the spread then also says where runs are thin; a committee for campaign refine, which retrains alike)")
    tr.add_argument("--threads", type=int, default=0, metavar="N", help="PyTorch threads (default 0: PyTorch's choice)")
    tr.add_argument("--no-mlflow", action="store_true", help="do not record the training as an MLflow run")
    tr.add_argument("--no-promote", action="store_true", help="register the model but never move the champion alias")
    tr.add_argument("--json", action="store_true", help="print one JSON object")
    tr.set_defaults(func=_train)
    ev = subparsers.add_parser("evaluate", help="accuracy and coverage of a surrogate on test campaigns")
    from surrogate.registry import MODEL_CHOICES

    ev.add_argument("--model", default="champion", metavar="MODEL", help=f"{MODEL_CHOICES} (default champion)")
    ev.add_argument("--campaign", action="append", metavar="NAME", help=f"test campaign (repeatable; default {', '.join(TEST)})")
    _root_flag(ev)
    ev.add_argument("--out", default=None, metavar="DIR", help="write metrics and figures here")
    ev.add_argument("--json", action="store_true", help="print one JSON object")
    ev.set_defaults(func=_evaluate)


def refine(args: argparse.Namespace) -> int:
    """``targetmotion campaign refine``: FE runs where the ensemble disagrees most, then a retrained model."""
    from sampling.campaign import run_tracked
    from sampling.executors import make_executor
    from sampling.store import ResultStore
    from surrogate.active import existing_units, manifest_of, select, spaces_of, stored_selection
    from surrogate.pipeline import fit_only_of, load_tables, train_evaluate_log
    from surrogate.registry import load
    from surrogate.train import TrainConfig, split_seed

    if args.n < 1:
        raise ValueError(f"--n: got {args.n}; at least 1 point")
    root = Path(args.root)
    model = load(args.model)
    base = list(args.campaign or model.meta["campaigns"])
    name = args.name or f"refine_{model.meta['data_hash'][:8]}_n{args.n}" + ("" if args.rule == "covering" else f"_{args.rule}")
    if name in base:
        raise ValueError(f"--name: {name!r} is one of the campaigns the model was trained on; choose another")
    store = ResultStore(root / name)
    existing = store.manifest()
    if existing is not None and existing.get("design") == "refine":
        selection = stored_selection(existing)
        if selection.n != args.n:
            raise ValueError(f"--name: refinement {name!r} exists with {selection.n} points, not {args.n}; choose another --name")
        if selection.rule != args.rule:
            raise ValueError(f"--rule: refinement {name!r} was picked by rule {selection.rule!r}, not {args.rule!r}; "
                             "choose another --name")
        logger.info("refine: resuming %s (%d points picked earlier)", name, selection.n)
        manifest = existing
    else:
        sampled = [b for b in base if (ResultStore(root / b).manifest() or {}).get("space") is not None]
        spaces = spaces_of(sampled, root)
        tables = list(load_tables(base, root).values())
        seed = args.seed if args.seed is not None else int(model.meta["data_hash"][:8], 16) % 2**31
        selection = select(model, spaces, args.n, pool=args.pool, seed=seed, existing=[existing_units(s, tables) for s in spaces],
                           rule=args.rule)
        manifest = manifest_of(selection, args.model, base)
    executor = make_executor(args.executor, args.workers, args.scheduler)
    params = None if args.no_mlflow else {"design": "refine", "n": args.n, "seed": selection.designs[0].seed, "pool": args.pool, "rule": selection.rule, "model": args.model,
                                          "base_campaigns": ",".join(base), "executor": repr(executor)}
    summary = run_tracked(store, selection.points(), manifest, executor, params, progress=not args.json)
    out: dict[str, Any] = {"campaign": name, "picked": selection.n, "ran": summary.ran, "failed": summary.failed,
                           "spaces": [{"geometry": d.space.base.geometry, "support": d.space.base.support, "points": d.n}
                                      for d in selection.designs]}
    if not args.no_retrain:
        train_tables = load_tables(base + [name], root)
        test_tables = load_tables(args.test_campaign or list(TEST), root, required=bool(args.test_campaign))
        tc = dict(model.meta["train_config"], split=tuple(model.meta["train_config"]["split"]))
        if args.train_seed is not None:
            tc["split_seed"] = split_seed(tc)  # another initialisation, the base's split kept
            tc["seed"] = args.train_seed
        # The model's own fit-only campaigns stay so, and every refinement is.
        fit_only = fit_only_of(base + [name], root, [c for c in model.meta.get("fit_only_campaigns", []) if c in base])
        r = train_evaluate_log(train_tables, test_tables, TrainConfig(**tc), Path(args.out) if args.out else home_path("models", name),
                               mlflow=not args.no_mlflow, promote=not args.no_promote,
                               tags={"purpose": "refine", "refine_campaign": name, "base_campaigns": ",".join(base)},
                               fit_only=fit_only, progress=not args.json)
        out.update(model=str(r["model_dir"]), trained_runs=r["n_runs"], test=r["metrics"]["overall"],
                   per_case=r["metrics"]["per_case"], mlflow=r["mlflow"])
    if args.json:
        print(dumps_json(out))
    else:
        where = ", ".join(f"{s['points']} {s['geometry']}/{s['support']}" for s in out["spaces"])
        print(f"refinement {name}: {selection.n} points where the ensemble disagrees most ({where}); "
              f"{summary.ran} FE runs ({summary.failed} failed)")
        if "model" in out:
            print(f"retrained on {out['trained_runs']} runs ({', '.join(base + [name])}); model {out['model']}")
            _report(r["metrics"], None, False)
    return 0


def register_refine(campaign_subparsers: Any, executors: tuple[str, ...]) -> None:
    from sampling.cli import root_flag as _root_flag

    rf = campaign_subparsers.add_parser("refine", help="active learning: FE runs where the surrogate's ensemble disagrees most, then retrain")
    from surrogate.registry import MODEL_CHOICES

    rf.add_argument("--model", default="champion", metavar="MODEL", help=f"{MODEL_CHOICES} (default champion)")
    rf.add_argument("--n", type=int, required=True, help="number of FE points to add")
    rf.add_argument("--campaign", action="append", metavar="NAME", help="base campaigns (repeatable; default: those the model was trained on)")
    rf.add_argument("--test-campaign", action="append", metavar="NAME", help=f"test campaign (repeatable; default {', '.join(TEST)})")
    rf.add_argument("--name", help="the refinement campaign's name (default refine_<data hash>_n<N>)")
    rf.add_argument("--pool", type=int, default=4096, metavar="N", help="candidates per space (scrambled Sobol'; default 4096)")
    rf.add_argument("--rule", choices=("covering", "mixed", "peak"), default="covering",  # surrogate.active.RULES (not imported: torch)
                    help="covering: the disagreement each pick removes from the pool (default); mixed: covering with every other pick "
                         "the largest remaining disagreement; peak: the largest disagreements, spread apart")
    rf.add_argument("--seed", type=int, default=None, help="seed of the candidate pool (default: from the model's data hash)")
    rf.add_argument("--train-seed", type=int, default=None,
                    help="seed of the retraining's initialisation (default: the model's; the split stays the model's)")
    rf.add_argument("--out", metavar="DIR", help="where the retrained model goes (default models/<name> in the state home)")
    rf.add_argument("--executor", choices=executors, default="process",
                    help="where the FE runs go: this process, a process pool, or Dask (default process)")
    rf.add_argument("--workers", type=int, default=2, metavar="N", help="worker processes (default 2)")
    rf.add_argument("--scheduler", metavar="ADDRESS", help="an existing Dask scheduler, e.g. tcp://HOST:PORT (implies --executor dask)")
    _root_flag(rf)
    rf.add_argument("--no-retrain", action="store_true", help="only run the FE points")
    rf.add_argument("--no-mlflow", action="store_true", help="do not record the refinement as MLflow runs")
    rf.add_argument("--no-promote", action="store_true", help="register the retrained model but never move the champion alias")
    rf.add_argument("--json", action="store_true", help="print one JSON object")
    rf.set_defaults(func=refine)
