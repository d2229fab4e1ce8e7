"""The worked plug-in against a diagnosis: data with a graded gel hidden, diagnosed without and with it.

    python scripts/plugin_diagnosis.py [--seeds 1 2 3] [--gradient 0.03] [--out runs/reports/plugin_diagnosis]

Installs ``examples/plugins/graded_gel`` with pip into a temporary directory (no file of the package, no
change to the environment), then for each seed: the measurement file of a synthetic experiment with the
graded gel hidden (``validation.synthetic``: fine-mesh truth, perturbed phantoms, three repeats, as the
battery makes its files), ``diagnose`` with the built-in library only, and again with the plug-in among the
candidates; the winner applied (``Diagnosis.best_config``) and its held-out error against the baseline's.
Writes ``summary.json`` and ``table.md``. FE runs go to ``runs/cache/plugin_truth`` and
``runs/cache/plugin_diagnose`` (reused on a second run).
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "plugins" / "graded_gel"


def install(target: Path) -> None:
    src = shutil.copytree(EXAMPLE, target / "src", ignore=shutil.ignore_patterns("build", "*.egg-info", "__pycache__"))
    subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation", "--target",
                    str(target / "site"), str(src)], check=True)
    sys.path.insert(0, str(target / "site"))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument("--gradient", type=float, default=0.03, help="the hidden gradient_per_mm (between grid values)")
    ap.add_argument("--truth-cache", default=str(ROOT / "runs" / "cache" / "plugin_truth"))
    ap.add_argument("--cache", default=str(ROOT / "runs" / "cache" / "plugin_diagnose"))
    ap.add_argument("--out", default=str(ROOT / "runs" / "reports" / "plugin_diagnosis"))
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        install(Path(tmp))
        from fem.effects import BUILT_IN, registry
        from fem.io import atomic_write_text
        from fem.params import EffectSpec, ModelConfig
        from validation.diagnose import candidates, diagnose
        from validation.synthetic import Truth, measurements

        assert "graded_gel" in registry(), "the plug-in was not found after installing it"
        built_in = [n for n in candidates() if n in BUILT_IN]
        rows = []
        for seed in args.seeds:
            t0 = time.perf_counter()
            df = measurements(Truth(EffectSpec("graded_gel", {"gradient_per_mm": args.gradient}), seed), args.truth_cache)
            t1 = time.perf_counter()
            without = diagnose(df, ModelConfig(), effects=built_in, cache=args.cache)
            t2 = time.perf_counter()
            with_ = diagnose(df, ModelConfig(), cache=args.cache)
            t3 = time.perf_counter()
            top = with_.ranking[0]
            applied = with_.best_config() if with_.outcome == "missing" else None
            rows.append({
                "seed": seed, "truth_gradient_per_mm": args.gradient,
                "without": {"outcome": without.outcome, "message": without.message,
                            "ranking": [s.name for s in without.ranking[:3]]},
                "with": {"outcome": with_.outcome, "message": with_.message, "ranking": [s.name for s in with_.ranking[:3]],
                         "fitted": top.best, "interval": top.interval,
                         "covers_truth": bool(top.interval and top.interval[0] <= args.gradient <= top.interval[1]),
                         "heldout_rms_z": top.heldout_rms_z, "baseline_heldout_rms_z": with_.baseline_heldout_rms_z,
                         "heldout_ratio": top.heldout_rms_z / with_.baseline_heldout_rms_z,
                         "applied": None if applied is None else applied.to_dict()["effects"]},
                "truth_s": t1 - t0, "without_s": t2 - t1, "with_s": t3 - t2,
            })
            print(json.dumps(rows[-1], default=str)[:600], flush=True)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "summary.json", json.dumps({"command": "python scripts/plugin_diagnosis.py", "rows": rows},
                                                       indent=1, default=str))
    lines = ["| seed | built-in library only | with the plug-in: first | fitted (interval), truth | held-out error after / before |",
             "| --- | --- | --- | --- | --- |"]
    for r in rows:
        w = r["with"]
        iv = "-" if not w["interval"] else f"{w['interval'][0]:.4g}-{w['interval'][1]:.4g}"
        lines.append(f"| {r['seed']} | {r['without']['outcome']} | {w['ranking'][0]} ({w['outcome']}) | "
                     f"{w['fitted']:.4g} ({iv}), {r['truth_gradient_per_mm']:g} | {w['heldout_ratio']:.3f} |")
    atomic_write_text(out / "table.md", "\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
