"""The diagnosis held against hidden effects: synthetic measurement files (:mod:`validation.synthetic`),
each with one effect (or none) hidden, diagnosed with the full library, and the outcome scored.

The diagnosis's FE runs (its grids, the sensitivities, the reference baseline) do not depend on the data,
so they are shared by every file through one result store; each file costs its own truth runs and one
confirmation run.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from fem.params import EffectSpec, ModelConfig
from validation.diagnose import diagnose, json_value
from validation.synthetic import Truth, measurements

HIDDEN: dict[str, EffectSpec] = {
    "rupture": EffectSpec("rupture", {"threshold_n": 0.45, "residual_fraction": 0.5}),
    "support_condition": EffectSpec("support_condition", {"mode": "foundation", "stiffness": 5e-4}),
    "near_incompressible": EffectSpec("near_incompressible", {"poisson_ratio": 0.46, "scope": "gel"}),
    "viscoelastic": EffectSpec("viscoelastic", {"g1": 0.47, "tau1_s": 1.0}),
    "contact_friction": EffectSpec("contact_friction", {"law": "coulomb", "coefficient": 0.5}),
}
"""The hidden effects, each at a magnitude between the diagnosis's grid values."""


PAIRS: tuple[tuple[str, str], ...] = (("contact_friction", "rupture"), ("support_condition", "viscoelastic"),
                                      ("near_incompressible", "rupture"))
"""The pairs hidden together (each effect at its ``HIDDEN`` magnitude): a force-borne and a motion-borne effect,
two that act on the whole curve, and a stiffening with a puncture."""
BONDED = EffectSpec("contact_friction", {"law": "bonded"})
"""An indentor bonded to the skin: the contact law no Coulomb coefficient of the grid reaches."""
BONDED_PHANTOMS: tuple[tuple[str, str, float], ...] = (("cube", "full", 0.0), ("cube", "full", 3.0), ("cube", "partial", 0.0))


@dataclass
class Case:
    hidden: str | None
    """The hidden effect's name; a pair's names joined by ``+``."""
    seed: int
    library: tuple[str, ...] | None = None
    """The candidates offered (``None``: the whole library)."""
    kind: str = "single"
    """``single`` (``HIDDEN``), ``pair`` (two of them) or ``bonded`` (``BONDED`` on the cube's phantoms)."""

    @property
    def names(self) -> tuple[str, ...]:
        return () if self.hidden is None else tuple(self.hidden.split("+"))


def cases(seeds: Sequence[int] = (1, 2, 3), null_seeds: Sequence[int] = (11, 12, 13, 14, 15),
          out_of_library: Sequence[int] = (21,)) -> list[Case]:
    from fem.effects import BUILT_IN
    from validation.diagnose import candidates

    out = [Case(name, seed) for name in HIDDEN for seed in seeds]
    out += [Case(None, seed) for seed in null_seeds]
    out += [Case("rupture", seed, tuple(n for n in sorted(candidates()) if n != "rupture" and n in BUILT_IN)) for seed in out_of_library]
    return out


def pair_cases(seeds: Sequence[int] = (1, 2, 3)) -> list[Case]:
    return [Case("+".join(pair), seed, kind="pair") for pair in PAIRS for seed in seeds]


def bonded_cases(seeds: Sequence[int] = (1, 2, 3)) -> list[Case]:
    return [Case("contact_friction", seed, kind="bonded") for seed in seeds]


def _truth(case: Case) -> Truth:
    if case.kind == "bonded":
        return Truth(BONDED, case.seed, phantoms=BONDED_PHANTOMS)
    if case.kind == "pair":
        return Truth(tuple(HIDDEN[n] for n in case.names), case.seed)
    return Truth(None if case.hidden is None else HIDDEN[case.hidden], case.seed)


def _truth_value(case: Case, effect: str, parameter: str | None) -> Any:
    """The hidden value of ``effect``'s fitted ``parameter`` (the bonded law: an unlimited coefficient)."""
    if case.kind == "bonded":
        return math.inf if effect == "contact_friction" and parameter == "coefficient" else None
    if effect not in case.names or parameter is None:
        return None
    return HIDDEN[effect].params.get(parameter)


def _fitted(case: Case, s: Any) -> dict[str, Any]:
    """One fitted effect against the hidden truth: its value, interval and whether the interval covers it."""
    truth = _truth_value(case, s.name, s.parameter)
    return {"effect": s.name, "parameter": s.parameter, "fitted": json_value(s.best), "fitted_label": s.label, "truth": json_value(truth),
            "interval": None if s.interval is None else [json_value(v) for v in s.interval],
            "interval_open_ends": None if s.profile is None else [s.profile.open_low, s.profile.open_high],
            "covers_truth": None if truth is None or s.profile is None else bool(s.profile.covers(truth))}


def run_case(case: Case, cache: Any, truth_cache: Any, config: ModelConfig | None = None,
             max_effects: int | None = None) -> dict[str, Any]:
    """Diagnose one synthetic file; the outcome with what the scoring needs (``max_effects``: the diagnosis's
    default when ``None``)."""
    t0 = time.perf_counter()
    df = measurements(_truth(case), truth_cache)
    t1 = time.perf_counter()
    kw = {} if max_effects is None else {"max_effects": max_effects}
    d = diagnose(df, config or ModelConfig(), effects=case.library, cache=cache, **kw)
    names = [s.name for s in d.ranking]
    top = d.ranking[0] if d.ranking else None
    first = None if top is None else _fitted(case, top)
    if first is not None and top.name not in case.names:
        first.update(truth=None, covers_truth=None)
    set_z = d.selection_heldout_rms_z
    return {
        "hidden": case.hidden, "kind": case.kind, "seed": case.seed,
        "library": "all" if case.library is None else "without " + (case.hidden or ""),
        "outcome": d.outcome, "ranking": names[:4], "rank_of_hidden": names.index(case.hidden) + 1 if case.hidden in names else None,
        "ranks_of_hidden": {n: names.index(n) + 1 if n in names else None for n in case.names},
        "fitted": None if first is None else first["fitted"], "truth": None if first is None else first["truth"],
        "interval": None if first is None else first["interval"],
        "interval_open_ends": None if first is None else first["interval_open_ends"],
        "covers_truth": None if first is None else first["covers_truth"],
        "selected": [s.name for s in d.selected], "selected_fits": [_fitted(case, s) for s in d.selected],
        "steps": [{k: r.get(k) for k in ("added", "heldout_rms_z", "objective", "evidence", "why")} for r in d.steps],
        "heldout_rmse_mm": None if top is None else top.heldout_rmse_mm,
        "baseline_heldout_rmse_mm": d.baseline_heldout_rmse_mm, "baseline_heldout_rms_z": d.baseline_heldout_rms_z,
        "quantities": d.quantities,
        # the ranking's held-out error (every quantity in units of its uncertainty), and the motion's alone in mm
        "heldout_ratio": None if top is None else top.heldout_rms_z / d.baseline_heldout_rms_z,
        "heldout_ratio_motion_mm": None if top is None else top.heldout_rmse_mm / d.baseline_heldout_rmse_mm,
        # the selected set's against the single best effect's (1 when one effect is selected)
        "set_vs_single_heldout": None if top is None or set_z is None else set_z / top.heldout_rms_z,
        "baseline_nuisance": d.baseline_nuisance, "set_nuisance": d.best_nuisance,
        "worst_group": None if d.worst_group is None else f"{d.worst_group['family']}: {d.worst_group['group']}",
        "indistinguishable": d.indistinguishable, "message": d.message,
        "truth_s": t1 - t0, "diagnosis_s": time.perf_counter() - t1,
    }


def score(results: list[dict[str, Any]]) -> dict[str, Any]:
    """The battery's figures: how often the hidden effect came first, the null said none, and so on."""
    results = [r for r in results if r.get("kind", "single") == "single"]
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
        # a second effect selected where one is hidden, and any selected in a null file
        "second_effect_added": sum(1 for r in hidden if len(r.get("selected", [])) > 1),
        "null_selecting_an_effect": sum(1 for r in null if r.get("selected")),
        "max_diagnosis_s": max((r["diagnosis_s"] for r in results), default=0.0),
        # the fitted parameters' intervals against the hidden values (the files where the hidden effect came first)
        "intervals": sum(1 for r in first if r.get("covers_truth") is not None),
        "intervals_covering_truth": sum(1 for r in first if r.get("covers_truth")),
        "zero_width_intervals": sum(1 for r in results if _zero_width(r)),
    }


def _zero_width(r: dict[str, Any]) -> bool:
    ivs = [r.get("interval")] + [f["interval"] for f in r.get("selected_fits", [])]
    return any(iv and iv[0] == iv[1] for iv in ivs)


def score_pairs(results: list[dict[str, Any]]) -> dict[str, Any]:
    """The pair and bonded files' figures: both hidden effects selected, the selected parameters' intervals
    against the truth, the pair's held-out error against the single best effect's; the bonded law named."""
    pairs = [r for r in results if r.get("kind") == "pair"]
    bonded = [r for r in results if r.get("kind") == "bonded"]
    both = [r for r in pairs if r["outcome"] == "missing" and set(r["hidden"].split("+")) <= set(r["selected"])]
    fits = [f for r in pairs for f in r["selected_fits"] if f["covers_truth"] is not None]
    ratios = [r["set_vs_single_heldout"] for r in both if r["set_vs_single_heldout"] is not None]

    def reaches_bonded(r: dict[str, Any]) -> bool:
        f = r["selected_fits"][0] if r["selected_fits"] else None
        return (r["ranking"][:1] == ["contact_friction"] and f is not None and f["effect"] == "contact_friction"
                and (f["fitted"] == "inf" or bool(f["interval"]) and f["interval"][1] == "inf"))

    return {
        "pair_cases": len(pairs), "both_named": len(both),
        "pair_fitted_parameters": len(fits), "pair_intervals_covering_truth": sum(1 for f in fits if f["covers_truth"]),
        "pair_coverage": sum(1 for f in fits if f["covers_truth"]) / max(len(fits), 1),
        "max_pair_vs_single_heldout": max(ratios, default=None),
        "pair_heldout_within_a_third_of_single": sum(1 for x in ratios if x <= 1 / 3),
        "bonded_cases": len(bonded), "bonded_first_reaching_the_law": sum(1 for r in bonded if reaches_bonded(r)),
        "bonded_nuisance_shift_reported": sum(1 for r in bonded if "the baseline moves" in r["message"]),
        "bonded_evidence_strong": sum(1 for r in bonded if r["steps"] and r["steps"][0].get("evidence") in ("strong", "very strong")),
        "zero_width_intervals": sum(1 for r in pairs + bonded if _zero_width(r)),
        "max_diagnosis_s": max((r["diagnosis_s"] for r in pairs + bonded), default=0.0),
    }


STORY_SEED = 5
"""The seed of the rupture story's measurement file (``scripts/rupture_story.sh``, and its slow test)."""

TRUTH_STORE = Path("runs") / "cache" / "truth"
"""The committed result store of the truths (the fine-mesh FE runs behind the battery's measurement files and
the story's): the slow tests start from a copy of it, as from a lab's files.
``python scripts/diagnosis_battery.py --truths-only`` regenerates it (:func:`run_truths`)."""
DIAGNOSIS_STORE = Path("runs") / "cache" / "diagnose"
"""The committed result store of the model side (every FE grid the batteries' and the story's diagnoses ask for,
at the diagnosis mesh): the slow tests re-derive the batteries from it, and fail if a run is missing (a new model
version: refill it by running them with ``TARGETMOTION_TEST_STORES``, see ``tests/test_diagnose.py``)."""


def truth_runs(selection: Sequence[Case] | None = None, story: bool = True) -> list[tuple[Any, ModelConfig]]:
    """The FE runs behind the measurement files of ``selection`` (default: the single, pair and bonded batteries) and, with
    ``story``, of the rupture story."""
    from validation.synthetic import truth_jobs

    truths = [_truth(c) for c in (selection if selection is not None else cases() + pair_cases() + bonded_cases())]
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
    singles = any(c.kind == "single" for c in selection)
    scores = score(results) if singles else {}
    if any(c.kind != "single" for c in selection):
        scores.update({f"pairs_{k}" if singles and k in scores else k: v for k, v in score_pairs(results).items()})
    return results, scores
