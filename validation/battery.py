"""The diagnosis held against hidden effects: synthetic measurement files (:mod:`validation.synthetic`),
each with one effect (or none) hidden, diagnosed with the full library, and the outcome scored.

The diagnosis's FE runs (its grids, the sensitivities, the reference baseline) do not depend on the data,
so they are shared by every file through one result store; each file costs its own truth runs and one
confirmation run.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from fem.params import EffectSpec, ModelConfig
from validation.diagnose import diagnose
from validation.synthetic import Truth, measurements

HIDDEN: dict[str, EffectSpec] = {
    "rupture": EffectSpec("rupture", {"threshold_n": 0.45, "residual_fraction": 0.5}),
    "support_condition": EffectSpec("support_condition", {"mode": "foundation", "stiffness": 5e-4}),
    "near_incompressible": EffectSpec("near_incompressible", {"poisson_ratio": 0.46, "scope": "gel"}),
    "viscoelastic": EffectSpec("viscoelastic", {"g1": 0.47, "tau1_s": 1.0}),
    "contact_friction": EffectSpec("contact_friction", {"law": "coulomb", "coefficient": 0.5}),
}
"""The hidden effects, each at a magnitude between the diagnosis's grid values."""


@dataclass
class Case:
    hidden: str | None
    seed: int
    library: tuple[str, ...] | None = None
    """The candidates offered (``None``: the whole library)."""


def cases(seeds: Sequence[int] = (1, 2, 3), null_seeds: Sequence[int] = (11, 12, 13, 14, 15),
          out_of_library: Sequence[int] = (21,)) -> list[Case]:
    from fem.effects import BUILT_IN
    from validation.diagnose import candidates

    out = [Case(name, seed) for name in HIDDEN for seed in seeds]
    out += [Case(None, seed) for seed in null_seeds]
    out += [Case("rupture", seed, tuple(n for n in sorted(candidates()) if n != "rupture" and n in BUILT_IN)) for seed in out_of_library]
    return out


def _truth(case: Case) -> Truth:
    return Truth(None if case.hidden is None else HIDDEN[case.hidden], case.seed)


def run_case(case: Case, cache: Any, truth_cache: Any, config: ModelConfig | None = None) -> dict[str, Any]:
    """Diagnose one synthetic file; the outcome with what the scoring needs."""
    t0 = time.perf_counter()
    df = measurements(_truth(case), truth_cache)
    t1 = time.perf_counter()
    d = diagnose(df, config or ModelConfig(), effects=case.library, cache=cache)
    names = [s.name for s in d.ranking]
    top = d.ranking[0] if d.ranking else None
    truth = None
    if top is not None and case.hidden == top.name and top.parameter is not None:
        truth = HIDDEN[case.hidden].params.get(top.parameter)
    return {
        "hidden": case.hidden, "seed": case.seed, "library": "all" if case.library is None else "without " + (case.hidden or ""),
        "outcome": d.outcome, "ranking": names[:4], "rank_of_hidden": names.index(case.hidden) + 1 if case.hidden in names else None,
        "fitted": None if top is None else top.best, "truth": truth,
        "interval": None if top is None or top.interval is None else list(top.interval),
        "interval_open_ends": None if top is None or top.profile is None else [top.profile.open_low, top.profile.open_high],
        "covers_truth": None if truth is None or top.profile is None else bool(top.profile.covers(truth)),
        "heldout_rmse_mm": None if top is None else top.heldout_rmse_mm,
        "baseline_heldout_rmse_mm": d.baseline_heldout_rmse_mm, "quantities": d.quantities,
        # the ranking's held-out error (every quantity in units of its uncertainty), and the motion's alone in mm
        "heldout_ratio": None if top is None else top.heldout_rms_z / d.baseline_heldout_rms_z,
        "heldout_ratio_motion_mm": None if top is None else top.heldout_rmse_mm / d.baseline_heldout_rmse_mm,
        "worst_group": None if d.worst_group is None else f"{d.worst_group['family']}: {d.worst_group['group']}",
        "indistinguishable": d.indistinguishable, "message": d.message,
        "truth_s": t1 - t0, "diagnosis_s": time.perf_counter() - t1,
    }


def score(results: list[dict[str, Any]]) -> dict[str, Any]:
    """The battery's figures: how often the hidden effect came first, the null said none, and so on."""
    hidden = [r for r in results if r["hidden"] is not None and r["library"] == "all"]
    null = [r for r in results if r["hidden"] is None]
    outside = [r for r in results if r["library"] != "all"]
    first = [r for r in hidden if r["outcome"] == "missing" and r["rank_of_hidden"] == 1]
    top2 = [r for r in hidden if r["rank_of_hidden"] in (1, 2)]
    second_flagged = [r for r in hidden if r["rank_of_hidden"] == 2 and any(r["hidden"] in p["effects"] for p in r["indistinguishable"])]
    return {
        "hidden_cases": len(hidden), "first": len(first), "first_fraction": len(first) / max(len(hidden), 1),
        "top_two": len(top2), "second_and_flagged_indistinguishable": len(second_flagged), "heldout_halved": sum(1 for r in first if r["heldout_ratio"] <= 0.5),
        "null_cases": len(null), "null_none_detectable": sum(1 for r in null if r["outcome"] == "none_detectable"),
        "out_of_library_cases": len(outside), "out_of_library_flagged": sum(1 for r in outside if r["outcome"] == "not_in_library"),
        "max_diagnosis_s": max((r["diagnosis_s"] for r in results), default=0.0),
        # the fitted parameters' intervals against the hidden values (the files where the hidden effect came first)
        "intervals": sum(1 for r in first if r.get("covers_truth") is not None),
        "intervals_covering_truth": sum(1 for r in first if r.get("covers_truth")),
        "zero_width_intervals": sum(1 for r in results if r.get("interval") and r["interval"][0] == r["interval"][1]),
    }


STORY_SEED = 5
"""The seed of the rupture story's measurement file (``scripts/rupture_story.sh``, and its slow test)."""

TRUTH_STORE = Path("runs") / "cache" / "truth"
"""The committed result store of the truths (the fine-mesh FE runs behind the battery's measurement files and
the story's): the slow tests start from a copy of it, as from a lab's files, and diagnose from nothing.
``python scripts/diagnosis_battery.py --truths-only`` regenerates it (:func:`run_truths`)."""


def truth_runs(selection: Sequence[Case] | None = None, story: bool = True) -> list[tuple[Any, ModelConfig]]:
    """The FE runs behind the measurement files of ``selection`` (default: the whole battery) and, with
    ``story``, of the rupture story."""
    from validation.synthetic import truth_jobs

    truths = [_truth(c) for c in (selection if selection is not None else cases())]
    if story:
        truths.append(Truth(HIDDEN["rupture"], STORY_SEED))
    return [j for t in truths for j in truth_jobs(t)]


def run_truths(truth_cache: str | Path, selection: Sequence[Case] | None = None, workers: int = 2,
               story: bool = True) -> int:
    """Run the truths' FE runs (:func:`truth_runs`) that ``truth_cache`` does not hold, ``workers`` (at least
    2) at a time: each file's are independent of the diagnosis. Returns the number run."""
    from validation.predict import prefetch

    if workers < 2:
        raise ValueError(f"workers: got {workers}; the truths run on a pool of at least 2 processes")
    return prefetch(truth_runs(selection, story), truth_cache, workers)


def run_battery(cache: str | Path, truth_cache: str | Path, selection: Sequence[Case] | None = None,
                log: Any = None, workers: int = 2) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    selection = list(selection if selection is not None else cases())
    if workers > 1:
        run_truths(truth_cache, selection, workers, story=False)
    results = []
    for case in selection:
        r = run_case(case, cache, truth_cache)
        results.append(r)
        if log is not None:
            log(r)
    return results, score(results)
