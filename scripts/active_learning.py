"""Active learning against random sampling on fresh small campaigns (issue 5), replicated, with everything tracked.

    .venv/bin/python scripts/active_learning.py [--replicates 3] [--base 64] [--batch 32] [--rounds 2]
                                                [--seeds 0 1 2 3 4] [--rule covering|mixed|peak] [--tag al6]
                                                [--cases cube_full [hemisphere ...]] [--bagged]
                                                [--baselines random [lhs]] [--out DIR]

Each replicate ``b`` starts from its own fresh scrambled-Sobol' campaign of the baseline cube (``al_base``, seed
21, for ``b = 0``; ``al_base_b<b>``, seed ``21 + 100 b``, used by these studies only) and three arms add ``--batch``
FE runs to it per round. With ``--cases`` naming several cases, the base and each baseline batch are split evenly
between them (one campaign per case, ``al_<cases>_...``) and the active arm's batch is one refinement over all
their spaces, which decides how many runs each case gets; the test campaigns are ``test_<case>`` of each. The
first case's campaigns take the single-case study's seeds, so the two-case study's cube base and uniform batches
repeat the first points of the cube study's (``al_base``, ``al_uniform_r<k>``): the studies are not independent
of each other, and neither arm's comparison is affected (both arms share the base).

Names: campaign ``al_random_r<k>`` is the first study's LHS batch (its name from before the uniform arm existed);
the uniform arm's campaigns are ``al_uniform...`` and its models ``al..._random_r<k>_s<seed>``.

- active: ``targetmotion campaign refine --model M --n BATCH --rule RULE`` (the command itself, in this
  process): the points where the current model's ensemble disagrees most; it runs them and retrains;
- random: independent uniform points (design ``random``), what "the same number of random points" means;
- lhs: a maximin Latin hypercube of the same size, a space-filling design and the stronger baseline.

``--baselines`` names the arms the active one is compared with (default both; ``--baselines random`` spends no FE
runs or trainings on the LHS arm, for more replicates in the same time).

With ``--bagged`` the committee that scores the pool (the base's model of round 1, and each refinement's
retraining, which keeps its configuration) has bootstrap members (``TrainConfig.bootstrap``); every arm's evaluated
models are trained as without it, so the arms still differ by their runs only.

A replicate samples the design's variance (its base, the active arm's pool and picks, the baselines' draws);
every dataset of every arm is then trained with each of ``--seeds`` (the initialisation's variance) and
evaluated on the test campaign, which no arm saw. Every training of a replicate validates and calibrates on the
same runs of its base (split seed ``SPLIT_SEED``) and fits every added run (fit-only, as a refinement's runs
always are), so its arms differ by the runs they add and the seed only. (Studies up to tag al5 split the runs
anew with each training seed and added runs were split like the base; their reports regenerate at commit
2533129.) The comparison is paired: within a replicate, the active arm against each
baseline on the same base, the seed-mean of each metric. All FE runs are campaigns (resumable: rerun the script
and it continues; a finished training, or a retrained refinement, is not redone), every training is an MLflow run (purpose
``active-learning``) and none is promoted to champion.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from fem.io import atomic_write_text
from planner.cli import main as cli
from sampling.store import ResultStore
from surrogate.pipeline import load_tables, train_evaluate_log
from surrogate.train import TrainConfig

ROOT = Path("runs") / "campaigns"
MODELS = Path("runs") / "models" / "active_learning"
TM = [sys.executable, "-m", "planner.cli"]
ARMS = ("active", "random", "lhs")
METRICS = ("median_rel_error", "p95_rel_error", "max_rel_error")
COLOURS = {"active": "C0", "random": "C1", "lhs": "C2"}


SPLIT_SEED = 0
"""Every training of a replicate splits its base alike (validation, calibration) whatever its seed; the added runs
are fit-only (``surrogate.train``): the arms differ by the runs they add and the initialisation's seed only."""


CASES = {"cube_full": ("cube", "full"), "cube_partial": ("cube", "partial"), "hemisphere": ("hemisphere", "full")}
"""The cases a study can sample, with their test campaigns ``test_<case>``."""


@dataclasses.dataclass(frozen=True)
class Campaign:
    name: str
    case: str
    seed: int


@dataclasses.dataclass(frozen=True)
class Replicate:
    """The campaign and model names of replicate ``b`` of a study over ``cases``; the study of the baseline cube
    alone keeps the names of the first, unreplicated one (``al_base``, ``al_random_r<k>``, ``<tag>_refine_r<k>``)."""

    b: int
    tag: str
    cases: tuple[str, ...] = ("cube_full",)

    @property
    def legacy(self) -> bool:
        return self.cases == ("cube_full",)

    @property
    def study(self) -> str:
        return "" if self.legacy else "_" + "_".join(self.cases)

    @property
    def sfx(self) -> str:
        return "" if self.b == 0 else f"_b{self.b}"

    def base(self) -> list[Campaign]:
        if self.legacy:
            return [Campaign(f"al_base{self.sfx}", "cube_full", 21 + 100 * self.b)]
        return [Campaign(f"al{self.study}_base_{c}{self.sfx}", c, 21 + 100 * self.b + 1000 * i) for i, c in enumerate(self.cases)]

    def batch(self, arm: str, k: int) -> list[Campaign]:
        """Round ``k``'s campaigns of a baseline arm (one per case) and their design seeds."""
        if self.legacy:
            name = (f"al_random_r{k}" if self.b == 0 else f"al_lhs{self.sfx}_r{k}") if arm == "lhs" else f"al_uniform{self.sfx}_r{k}"
            return [Campaign(name, "cube_full", (30 if arm == "lhs" else 40) + k + 100 * self.b)]
        return [Campaign(f"al{self.study}_{arm}_{c}{self.sfx}_r{k}", c, (30 if arm == "lhs" else 40) + k + 100 * self.b + 1000 * i)
                for i, c in enumerate(self.cases)]

    def refinement(self, k: int) -> str:
        return f"{self.tag}{self.study}{self.sfx}_refine_r{k}"

    def model(self, what: str) -> Path:
        """Where a model goes: the active arm's under the rule's tag, the base's and the baselines' shared by every tag
        (a study under another training configuration, such as an earlier commit's split, retrains them in place)."""
        return MODELS / f"{self.tag if what.startswith('active') else 'al'}{self.study}{self.sfx}_{what}"


def campaign(c: Campaign, design: str, n: int) -> None:
    geometry, support = CASES[c.case]
    subprocess.run([*TM, "campaign", "run", "--design", design, "--n", str(n), "--seed", str(c.seed), "--name", c.name,
                    "--geometry", geometry, "--support", support, "--executor", "process", "--workers", "2", "--json"],
                   check=True, stdout=subprocess.DEVNULL)


def fit_key(campaigns: list[str], tests: list[str], seed: int, cfg: TrainConfig, fit_only: list[str]) -> dict:
    """What identifies a finished training in its ``al_fit.json``, as it reads back (tuples become lists). A
    configuration option added later enters the key only when set, so that older records still match."""
    config = {k: v for k, v in dataclasses.asdict(cfg).items() if k != "bootstrap" or v}
    return json.loads(json.dumps({"datasets": campaigns, "seed": seed, "test": tests if len(tests) > 1 else tests[0],
                                  "config": config, "fit_only": fit_only}))


def fit(campaigns: list[str], tests: list[str], seed: int, out: Path, cfg: TrainConfig, replicate: int, n_base: int) -> dict:
    """Train and evaluate once, the campaigns after the first ``n_base`` (the base) fit-only; a training already
    done on the same campaigns with the same seed, configuration and tests is read back (campaigns only grow by
    resuming, so their names stand for their data). The overall metrics, and each case's as ``<case> <metric>``
    when there are several."""
    record = out / "al_fit.json"
    fit_only = campaigns[n_base:]
    key = fit_key(campaigns, tests, seed, cfg, fit_only)
    if record.exists():
        done = json.loads(record.read_text())
        if {k: done.get(k) for k in key} == key:
            return done["metrics"]
    r = train_evaluate_log(load_tables(campaigns, ROOT), load_tables(tests, ROOT), dataclasses.replace(cfg, seed=seed),
                           out, promote=False, tags={"purpose": "active-learning", "datasets": ",".join(campaigns),
                                                     "replicate": str(replicate)}, fit_only=fit_only)
    metrics = r["metrics"]["overall"] | {"runs": r["n_runs"]}
    if len(tests) > 1:
        metrics |= {f"{case} {m}": v for case, cm in r["metrics"]["per_case"].items() for m, v in cm.items() if m in METRICS}
    atomic_write_text(record, json.dumps(key | {"metrics": metrics}, indent=1))
    return metrics


def grow(rep: Replicate, args: argparse.Namespace, cfg: TrainConfig) -> dict[str, list[list[str]]]:
    """Run (or resume) replicate ``rep``'s FE campaigns: its base and every arm's rounds; the datasets per round."""
    per_case = args.base // len(rep.cases), args.batch // len(rep.cases)
    base = rep.base()
    for c in base:
        campaign(c, "sobol", per_case[0])
    arms = {arm: [[c.name for c in base]] for arm in ("active", *args.baselines)}
    if args.bagged:  # the committee: the base's training with bootstrap members (refine retrains it alike)
        model = rep.model("active_committee")
        fit(arms["active"][0], args.tests, 0, model, dataclasses.replace(cfg, bootstrap=True), rep.b, len(base))
    else:  # the first round's model: the base's training with seed 0 (read back if done)
        model = rep.model("base_s0")
        fit(arms["active"][0], args.tests, 0, model, cfg, rep.b, len(base))
    for k in range(1, args.rounds + 1):
        name = rep.refinement(k)
        refined = rep.model(f"active_r{k}")
        bases = [x for c in arms["active"][-1] for x in ("--campaign", c)]
        tests = [x for t in args.tests for x in ("--test-campaign", t)]
        retrained = (refined / "model" / "surrogate.json").exists()  # a rerun only resumes the FE runs
        picked_by = (ResultStore(ROOT / name).manifest() or {}).get("model")
        if picked_by is not None and picked_by != str(model / "model"):  # refine would resume another committee's picks
            raise SystemExit(f"--tag {args.tag}: refinement {name} was picked by the model {picked_by}, not {model / 'model'} "
                             "(another committee: --bagged or not); give this study a new --tag")
        rc = cli(["campaign", "refine", "--model", str(model / "model"), "--n", str(args.batch), "--name", name,
                  *bases, *tests, "--rule", args.rule, "--no-promote", "--out", str(refined), "--json",
                  *(["--no-retrain", "--no-mlflow"] if retrained else [])])
        if rc != 0:
            raise SystemExit(f"campaign refine failed with exit code {rc}")
        arms["active"].append(arms["active"][-1] + [name])
        model = refined
        for arm in args.baselines:
            batch = rep.batch(arm, k)
            for c in batch:
                campaign(c, arm, per_case[1])
            arms[arm].append(arms[arm][-1] + [c.name for c in batch])
    return arms


def scopes(df: pd.DataFrame) -> dict[str, tuple[str, ...]]:
    """The metric columns per scope: ``overall`` and, with several cases, each case's."""
    out = {"overall": METRICS}
    for column in df.columns:
        if column.endswith(f" {METRICS[0]}"):
            case = column.split(" ")[0]
            out[case] = tuple(f"{case} {m}" for m in METRICS)
    return out


def paired(df: pd.DataFrame, metrics: tuple[str, ...]) -> pd.DataFrame:
    """Per replicate and round, the active arm's seed-mean of each metric against each baseline's."""
    means = df[df["round"] > 0].groupby(["replicate", "planned", "arm"])[list(metrics)].mean()
    rows = []
    for (b, runs), g in means.groupby(level=[0, 1]):
        g = g.droplevel([0, 1])
        for other in [a for a in ARMS[1:] if a in g.index]:
            rows.append({"replicate": b, "planned": runs, "against": other,
                         **{m: float(g.loc["active", m] - g.loc[other, m]) for m in metrics},
                         **{f"{m} ratio": float(g.loc["active", m] / g.loc[other, m]) for m in metrics}})
    return pd.DataFrame(rows)


def figure(df: pd.DataFrame, path: Path, title: str) -> None:
    """One row of panels (median, p95, max) per scope: each arm's mean over the designs of the seed-means, with
    their range over the designs."""
    rows = scopes(df)
    seed_means = df.groupby(["arm", "replicate", "planned"])[[m for ms in rows.values() for m in ms]].mean().reset_index()
    base = seed_means[seed_means["arm"] == "base"]
    fig = Figure(figsize=(11, 3.4 * len(rows)))
    for i, (scope, metrics) in enumerate(rows.items()):
        for j, metric in enumerate(metrics):
            ax = fig.add_subplot(len(rows), 3, 3 * i + j + 1)
            for n, arm in enumerate(a for a in ARMS if a in set(df["arm"])):
                g = pd.concat([base, seed_means[seed_means["arm"] == arm]]).groupby("planned")[metric]
                mean, lo, hi = 100 * g.mean(), 100 * g.min(), 100 * g.max()
                ax.errorbar(mean.index + (n - 1) * 1.5, mean, yerr=[mean - lo, hi - mean], marker="o", capsize=3,
                            color=COLOURS[arm], label=arm)
            ax.set_xlabel("FE runs in the training set")
            ax.set_ylabel(f"{METRICS[j].replace('_rel_error', '')} relative error (%)")
            ax.set_title(scope, fontsize="small")
            ax.grid(True, alpha=0.3)
    fig.axes[0].legend(frameon=False)
    fig.suptitle(title, fontsize="medium")
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def paired_figure(pairs: pd.DataFrame, path: Path, title: str) -> None:
    """Each design's ratio of the active arm's error to each baseline's (seed-means), one panel per metric and a
    row per scope: below 1 the active arm did better on that design."""
    scopes_ = list(dict.fromkeys(pairs["scope"]))
    fig = Figure(figsize=(11, 3.4 * len(scopes_)))
    for i, scope in enumerate(scopes_):
        g = pairs[pairs["scope"] == scope]
        ratios = [c for c in g.columns if c.endswith(" ratio") and g[c].notna().any()]
        for j, column in enumerate(ratios):
            ax = fig.add_subplot(len(scopes_), len(ratios), len(ratios) * i + j + 1)
            for n, (other, h) in enumerate(g.groupby("against", sort=False)):
                for b, hb in h.groupby("replicate"):
                    ax.plot(hb["planned"] + (n - 0.5) * 2.0, hb[column], marker="o", color=COLOURS[other], alpha=0.7,
                            label=f"against {other}" if b == h["replicate"].min() else None)
            ax.axhline(1.0, color="k", lw=0.8)
            ax.set_xlabel("FE runs in the training set")
            ax.set_ylabel(f"{column.split(' ')[-2].replace('_rel_error', '')} error: active / baseline")
            ax.set_title(scope, fontsize="small")
            ax.grid(True, alpha=0.3)
    fig.axes[0].legend(frameon=False, fontsize="small")
    fig.suptitle(title, fontsize="medium")
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def from_mlflow(df: pd.DataFrame) -> pd.DataFrame:
    """The study's trainings read back through the MLflow client (the tracking URI of ``sampling.tracking``): for
    each row of ``df``, of the unbagged runs tagged ``purpose=active-learning`` with its replicate, datasets and
    seed (a later study that retrains a shared dataset logs another), the one whose logged test metrics are
    nearest the row's, with those metrics in place of the row's and their largest difference (``deviation``);
    rows without such a run are left out."""
    from mlflow.tracking import MlflowClient

    from sampling.tracking import tracking_uri

    uri = tracking_uri()
    if uri.startswith("sqlite:///") and not Path(uri.removeprefix("sqlite:///")).exists():
        return pd.DataFrame()  # no store here (a fresh checkout): never build one just to read it
    client = MlflowClient(uri)
    experiments = [e.experiment_id for e in client.search_experiments()]
    runs: dict[tuple[str, str, str], list[dict[str, float]]] = {}
    for run in client.search_runs(experiments, "tags.purpose = 'active-learning'", max_results=50000):
        if run.data.params.get("bootstrap") == "True":
            continue  # a bagged committee (--bagged) shares a base's datasets and seed; no evaluated model is bagged
        if any(f"test_{m}" not in run.data.metrics for m in METRICS):
            continue  # a training killed before its evaluation was logged
        key = (run.data.tags.get("replicate"), run.data.tags.get("datasets"), run.data.params.get("seed"))
        runs.setdefault(key, []).append({m: run.data.metrics[f"test_{m}"] for m in METRICS})
    rows = []
    for row in df.to_dict("records"):
        found = runs.get((str(row["replicate"]), row["datasets"].replace("+", ","), str(row["seed"])), [])
        if found:
            logged = min(found, key=lambda m: max(abs(m[k] - row[k]) for k in METRICS))
            rows.append({**row, **logged, "deviation": max(abs(logged[k] - row[k]) for k in METRICS)})
    return pd.DataFrame(rows)


def wins(pair: pd.DataFrame, metrics: tuple[str, ...], ratios: bool = True) -> pd.DataFrame:
    """Per round and baseline, in how many designs the active arm's error is the lower, and the mean ratio."""
    short = {m: m.split(" ")[-1].replace("_rel_error", "") for m in metrics}
    return pair.groupby(["planned", "against"]).agg(
        **{f"{short[m]} active lower": (m, lambda d: f"{int((d < 0).sum())}/{d.size}") for m in metrics},
        **({f"{short[m]} ratio mean": (f"{m} ratio", "mean") for m in metrics} if ratios else {}))


def mlflow_lines(df: pd.DataFrame) -> list[str]:
    """The summary's MLflow section: how many of the table's trainings are runs in the tracking store that logged
    the table's test metrics, and the paired counts from the logged metrics."""
    try:
        tracked = from_mlflow(df)
    except Exception as exc:  # noqa: BLE001 - the report must not be lost to the store
        return ["## MLflow", "", f"The tracking store could not be read ({type(exc).__name__}: {exc}).", ""]
    if tracked.empty:
        return ["## MLflow", "", "None of these trainings is in this tracking store (they were trained elsewhere).", ""]
    return ["## MLflow", "",
            f"{len(tracked)} of the {len(df)} trainings are runs in the tracking store, read back through the MLflow client "
            f"(unbagged, tagged `purpose=active-learning`, with the row's replicate, datasets and seed; of several, the one "
            f"nearest the row's metrics); {int((tracked['deviation'] <= 1e-9).sum())} of them logged the table's test metrics "
            f"to 1e-9 (largest difference {tracked['deviation'].max():.1e}). The paired counts from the logged metrics:", "",
            wins(paired(tracked, METRICS), METRICS, ratios=False).to_markdown(), ""]


def report(df: pd.DataFrame, args: argparse.Namespace, out: Path) -> str:
    """``results.csv``, ``paired.csv``, the figures and ``summary.md`` (returned)."""
    atomic_write_text(out / "results.csv", df.to_csv(index=False))
    figure(df, out / "active_learning.png", f"Test error on {' + '.join(args.tests)}: mean over {args.replicates} designs of "
           f"the mean over {len(args.seeds)} training seeds; bars: range over the designs")
    command = (f"`.venv/bin/python scripts/active_learning.py --cases {' '.join(args.cases)} --replicates {args.replicates} "
               f"--base {args.base} --batch {args.batch} --rounds {args.rounds} --rule {args.rule} --tag {args.tag} "
               f"--seeds {' '.join(map(str, args.seeds))}{' --bagged' * args.bagged}"
               f"{'' if list(args.baselines) == list(ARMS[1:]) else ' --baselines ' + ' '.join(args.baselines)} --out {out}`")
    short = df[df["runs"] != df["planned"]]
    failed = ([f"Some FE runs failed: {len(short)} trainings have fewer runs than planned (`results.csv`, `runs` against "
               "`planned`); the tables compare by the planned count.", ""] if len(short) else [])
    text = ["# Active learning against random sampling", "",
            f"Rule {args.rule!r}{' with a bagged committee' * args.bagged}; cases {', '.join(args.cases)} (test campaigns {', '.join(args.tests)}); "
            f"{args.replicates} design{'s' * (args.replicates != 1)} (replicates), each dataset trained with seeds {args.seeds}; a base of {args.base} Sobol' runs, then "
            f"{args.rounds} rounds of {args.batch}. Command: {command}.", "", *failed]
    pairs = []
    for scope, metrics in scopes(df).items():
        seed_means = df.groupby(["arm", "planned", "replicate"])[list(metrics)].mean()
        summary = seed_means.groupby(level=[0, 1]).agg(["mean", "min", "max"])
        summary.columns = [f"{m.split(' ')[-1]} {a} (%)" for m, a in summary.columns]
        pair = paired(df, metrics)
        per_rep = (100 * seed_means).round(3).unstack("replicate")
        per_rep.columns = [f"{m.split(' ')[-1].replace('_rel_error', '')} b{r}" for m, r in per_rep.columns]
        pairs.append(pair.assign(scope=scope))
        text += [f"## {scope}", "", "Each arm: the seed-mean per design, then its mean and range over the designs.", "",
                 (100 * summary).round(3).to_markdown(), "",
                 "Paired, on the same base: `active lower` counts the designs where the active arm's error is the lower; "
                 "`ratio` is active / baseline, the mean over the designs.", "", wins(pair, metrics).round(3).to_markdown(), "",
                 "Per design (seed-mean, %):", "", per_rep.to_markdown(), ""]
    text += mlflow_lines(df)
    atomic_write_text(out / "paired.csv", pd.concat(pairs).to_csv(index=False))
    paired_figure(pd.concat(pairs), out / "paired.png", f"Per design (line: one design's rounds), the active arm's test error over "
                  f"the baseline's on the same base, each the mean over {len(args.seeds)} training seeds")
    atomic_write_text(out / "summary.md", "\n".join(text))
    return "\n".join(text)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--replicates", type=int, default=3, help="independent designs (base campaign and every arm's picks)")
    ap.add_argument("--base", type=int, default=64)
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4], help="training seeds per dataset")
    ap.add_argument("--rule", choices=("covering", "mixed", "peak"), default="covering", help="refine's batch rule")
    ap.add_argument("--cases", nargs="+", choices=tuple(CASES), default=["cube_full"],
                    help="the cases the fresh campaigns sample (the base and each baseline batch split evenly between them)")
    ap.add_argument("--bagged", action="store_true", help="the committee that scores the pool trained with bootstrap members "
                    "(TrainConfig.bootstrap); every arm's evaluated models are trained as without it")
    ap.add_argument("--baselines", nargs="+", choices=ARMS[1:], default=list(ARMS[1:]),
                    help="the arms the active one is compared with (each costs its FE runs and trainings)")
    ap.add_argument("--out", help="default runs/reports/active_learning[_<cases>] (the baseline cube alone: no suffix)")
    ap.add_argument("--report-only", action="store_true", help="regenerate the report (figures, tables, the MLflow section) "
                    "from the study's results.csv in --out (its replicates, seeds and baselines taken from it), without running or "
                    "retraining anything")
    ap.add_argument("--tag", default="al6", help="prefix of the refinement campaigns (a new selection rule gets a new tag; "
                    "committed: al2 = peak, al4 = covering scored by the largest spread over depth, al5 = covering "
                    "scored by its root mean square over depth, the current rule; al6 = al5's rule with fit-only added runs "
                    "and one split per replicate; al7 = rule mixed, as al6 otherwise; al8 = al6 with --bagged). A tag names campaigns, not a score: "
                    "a campaign picked anew is scored by the current rule (surrogate.active.SCORES, in its manifest)")
    args = ap.parse_args()
    if len(set(args.baselines)) != len(args.baselines):
        ap.error(f"--baselines: {' '.join(args.baselines)} names an arm twice")
    if len(set(args.cases)) != len(args.cases):
        ap.error(f"--cases: {' '.join(args.cases)} names a case twice")
    if args.base % len(args.cases) or args.batch % len(args.cases):
        ap.error(f"--base {args.base} and --batch {args.batch} must split evenly between the {len(args.cases)} cases")
    args.tests = [f"test_{c}" for c in args.cases]
    logging.basicConfig(level=logging.WARNING)
    cfg = TrainConfig(members=5, width=64, depth=3, threads=2, split_seed=SPLIT_SEED)

    study = Replicate(0, args.tag, tuple(args.cases)).study
    out = Path(args.out) if args.out else Path("runs") / "reports" / f"active_learning{study}"
    if args.report_only:
        if not (out / "results.csv").exists():
            ap.error(f"--report-only: no results.csv in {out}; run the study first (without --report-only)")
        df = pd.read_csv(out / "results.csv")
        args.replicates, args.seeds = int(df["replicate"].nunique()), sorted(int(x) for x in df["seed"].unique())
        args.baselines = [a for a in ARMS[1:] if a in set(df["arm"])]
        print(report(df, args, out))
        return 0
    rows = []
    for b in range(args.replicates):
        rep = Replicate(b, args.tag, tuple(args.cases))
        arms = grow(rep, args, cfg)
        for arm, datasets in arms.items():
            for k, names in enumerate(datasets):
                if k == 0 and arm != "active":
                    continue  # round 0 is the base, the same dataset for every arm
                for seed in args.seeds:
                    m = fit(names, args.tests, seed, rep.model(f"{arm}_r{k}_s{seed}" if k else f"base_s{seed}"), cfg, b,
                            len(rep.base()))
                    rows.append({"replicate": b, "arm": arm if k else "base", "round": k, "seed": seed,
                                 "planned": args.base + k * args.batch,
                                 "datasets": "+".join(names), **m})
                    print(json.dumps(rows[-1]), flush=True)
    print(report(pd.DataFrame(rows), args, out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
