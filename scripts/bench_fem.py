"""Benchmark of one FE run on the production mesh, against the naive pipeline on the same mesh.

    .venv/bin/python scripts/bench_fem.py [--case cube_full|cube_partial|hemisphere] [--repeats 3] [--skip-naive]
                                          [--effects-cost [--indentation MM] [--predictor-off]] [--kernels]
                                          [--iteration] [--openblas]

Prints the wall time per run split into meshing, assembly, factorisation (with the Schur complement on the
contact DOFs), tracking, contact and total (median of ``--repeats`` runs), the cost of a moduli-only change
(no reassembly), and ratios against the naive pipeline measured in the same process: scikit-fem's generic
form assembly and ``scipy.sparse.linalg.spsolve`` (SuperLU) for the linear system with the indentor's
displacement prescribed. A contact solve needs at least one linear solve per load step, so the naive
pipeline's per-run time is also given for ``load_steps`` solves (the measured single solve times the count:
marked as extrapolated). Times are machine- and load-dependent; the ratios are what to compare.

``--effects-cost``: each nonlinear effect's run (``large_deformation``: Newton in every one of the 20 load
steps), with the paper's sharp rim and with it rounded (``indentor_edge`` at its default radius), against the
linear run of the same mesh, load steps and indentation, all timed here: each of ``--repeats`` effect runs just
after a linear one, the ratio the median of the pairs' (the machine's load drifts over the minutes this takes);
``--indentation`` sets the depth (default the paper's 6 mm); ``--predictor-off`` times each large-deformation run
again without its load-step predictor right after it, the ratio the median of those pairs' (the predictor's own
gain, and that it leaves the motion and force as they were).

``--kernels``: the large deformation's internal force (``NeoHookean.internal_force``: deformation gradient,
stress from F's components, element forces, sum) on the production mesh, against the same computed the textbook
way (``numpy.einsum`` for F and the element forces, LAPACK's batched ``det`` and ``inv`` for the stress), both
timed here on one displacement field (median of ``--repeats`` sets of 10 calls).

``--openblas``: each run (linear; large deformation with the sharp rim and the rounded one) with OpenBLAS held to one
thread during it (``fem.threads``, the default) against OpenBLAS left at its own threads, back to back with the order
alternating, as the median of the pairs' time ratios; with each large-deformation run's substitution time.

``--iteration``: where a large-deformation run's time goes, with the sharp rim and the rounded one, from the
run's own accounting (``timings_s["newton_<part>"]``: the tangents' assembly, their factorisations, the
substitutions, the contact solves between them, the residuals), each part as a ratio to a linear run just before
it (the run of the pair with the median ratio of ``--repeats``, an odd count); the iterations' share, with the
run's fixed rest and a single factorisation, is the floor that no saving of factorisations can go below. Then one substitution with the Schur block (MKL PARDISO's split forward and back substitution) against a
solve with a factor that has none, on the tangent at rest, and what dropping the block would cost instead: the
zone's compliance from a solve with one right-hand side per contact DOF at each factorisation, and two
substitutions per iteration; and both solves again with MKL held to one thread, which shows whether they use both
cores (PARDISO's solve with a Schur block mostly does not; in one-off trials neither did a plain solve with a user's
ordering or a partial solve, ``iparm[4]`` and ``iparm[30]``, and ``iparm[24]`` changed nothing for the Schur solve).
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from unittest import mock

import numpy as np
import scipy.sparse.linalg as spla

from fem.assembly import elastic_operator, lame_parameters, naive_stiffness
from fem.cases import paper_cases
from fem.contact_zone import contact_zone
from fem.mesh import mesh_phantom
from fem.model import solve
from fem.params import ModelConfig


def _ours(params, config, repeats):
    runs = [solve(params, config, keep_field=False).result for _ in range(repeats)]
    keys = runs[0].timings_s.keys()
    return runs[0], {k: statistics.median(r.timings_s[k] for r in runs) for k in keys}


def _naive(params, config):
    pm = mesh_phantom(params, config.mesh_refinement)
    E = np.array([params.skin_modulus_mpa, 1e-3 * params.gel_modulus_kpa, params.target_modulus_mpa])
    tic = time.perf_counter()
    K, basis = naive_stiffness(pm.mesh, E[pm.material], params.poisson_ratio, config.element_order)
    t_asm = time.perf_counter() - tic
    # The same linear system as one contact iteration: support fixed, the zone pushed along the axis.
    sbasis = elastic_operator(pm.mesh, pm.material, 3, config.element_order).basis
    zone = contact_zone(pm, sbasis, config.element_order, config.indentation_mm)
    fixed_s = sbasis.get_dofs(pm.support_facets).all()
    fixed = (3 * fixed_s[:, None] + np.arange(3)).ravel()
    axis = int(np.argmax(np.abs(pm.geometry.axis)))
    pushed = 3 * zone.dofs + axis
    x = np.zeros(K.shape[0])
    x[pushed] = pm.geometry.axis[axis] * config.indentation_mm
    D = np.concatenate([fixed, pushed])
    I = np.setdiff1d(np.arange(K.shape[0]), D)
    rhs = -K[I][:, D] @ x[D]
    tic = time.perf_counter()
    spla.spsolve(K[I][:, I].tocsc(), rhs)
    t_solve = time.perf_counter() - tic
    return t_asm, t_solve, K.shape[0]


def _relative(a: float, b: float) -> float:
    """``|a - b|`` relative to ``b`` (absolute where ``b`` is 0: a step without contact force)."""
    return abs(a - b) / abs(b) if b else abs(a - b)


def _paired(params, config, effects, repeats, plain=None):  # noqa: ANN001, ANN202
    """``repeats`` pairs of a linear run and the run with ``effects``, each pair back to back: the effect run's
    result, its median time and the median of the pairs' time ratios (the machine's load drifts over minutes,
    and each ratio compares runs seconds apart), the linear times, and ``None``; or, given ``plain`` (a factory of
    context managers under which the effect run is repeated right after it: the predictor off), last ``(result,
    median time, median ratio of the effect run's time to it)`` of those."""
    results, times, linear, plains, plain_times = [], [], [], [], []
    for _ in range(repeats):
        linear.append(solve(params, config, keep_field=False).result.timings_s["total"])
        results.append(solve(params, config.replaced(effects=effects), keep_field=False).result)
        times.append(results[-1].timings_s["total"])
        if plain is not None:
            with plain():
                plains.append(solve(params, config.replaced(effects=effects), keep_field=False).result)
            plain_times.append(plains[-1].timings_s["total"])
    without = None if plain is None else (plains[0], statistics.median(plain_times),
                                          statistics.median(t / p for t, p in zip(times, plain_times)))
    return results[0], statistics.median(times), statistics.median(t / b for t, b in zip(times, linear)), linear, without


def effects_cost(case: str, repeats: int, indentation_mm: float, predictor_off: bool = False) -> dict:
    """Each nonlinear effect's run, with the sharp rim and the rounded one, against a linear run just before
    each of its repeats (``_paired``); with ``predictor_off`` each large-deformation run again without its
    load-step predictor, as a ratio to it."""
    import fem.newton as ld
    from fem.effects import registry

    params = paper_cases()[case]
    config = ModelConfig(indentation_mm=indentation_mm)
    solve(params, config.replaced(mesh_refinement=0.3), keep_field=False)  # warm-up (imports, gmsh, MKL)
    out = {"case": case, "indentation_mm": indentation_mm, "load_steps": config.load_steps}
    linear_all: list[float] = []
    for name in sorted(n for n, e in registry().items() if e.cost == "nonlinear"):
        # Each with the paper's sharp rim, and with the rim rounded (indentor_edge at its default radius).
        for label, effects in ((name, ({"name": name},)), (f"{name} + indentor_edge", ({"name": name}, {"name": "indentor_edge"}))):
            with_plain = predictor_off and name == "large_deformation"
            plain_runs = (lambda: mock.patch.object(ld, "PREDICTOR", False)) if with_plain else None
            result, t, ratio, linear, without = _paired(params, config, effects, repeats, plain_runs)
            linear_all += linear
            out[label] = {"total_s": t, "ratio_to_linear": ratio, "linear_s": statistics.median(linear),
                          **{k: v for k, v in result.effect_outputs.items() if isinstance(v, int)}}
            if with_plain:
                plain, t_plain, predictor_ratio = without
                out[label]["without_predictor"] = {
                    "total_s": t_plain, "predictor_time_ratio": predictor_ratio,
                    **{k: plain.effect_outputs[k] for k in ("newton_iterations", "tangent_factorizations", "indefinite_tangents", "step_cuts")},
                    "max_rel_difference": max(max(_relative(a.target_motion_mm, b.target_motion_mm), _relative(a.force_n, b.force_n))
                                              for a, b in zip(result.steps, plain.steps, strict=True))}
    out["linear_s"] = {"median": statistics.median(linear_all), "min": min(linear_all), "max": max(linear_all)}
    return out


def _einsum_internal_force(material, u: np.ndarray) -> np.ndarray:  # noqa: ANN001 - a NeoHookean
    """The reference, sharing no code with ``NeoHookean.internal_force`` but the final sum: ``F = I + u_a (x)
    grad N_a``, ``P = mu (F - F^-T) + lam ln J F^-T`` with LAPACK's ``det`` and ``inv``, and ``f_a = sum_q dx P
    grad N_a``, by ``numpy.einsum``."""
    F = np.eye(3) + np.einsum("eai,eqaj->eqij", u[material.dofs], material.grads, optimize=True)
    J, FinvT = np.linalg.det(F), np.linalg.inv(F).swapaxes(-1, -2)
    lam, mu = material.lam[:, None, None, None], material.mu[:, None, None, None]
    P = mu * (F - FinvT) + lam * np.log(J)[..., None, None] * FinvT
    return material._assemble(np.einsum("eq,eqij,eqaj->eai", material.dx, P, material.grads, optimize=True))


def _per_call(fn, repeats: int, calls: int) -> float:  # noqa: ANN001 - a callable
    """Seconds per call of ``fn``: the median of ``repeats`` sets of ``calls`` calls, after one call to warm up."""
    fn()
    sets = []
    for _ in range(repeats):
        tic = time.perf_counter()
        for _ in range(calls):
            fn()
        sets.append((time.perf_counter() - tic) / calls)
    return statistics.median(sets)


def _neo_hookean(params, config):  # noqa: ANN001, ANN202
    """The production mesh, the body and the large deformation's material of ``params``: ``(pm, body, material)``."""
    from fem.body import build_body
    from fem.effects import resolve_physics
    from fem.hyperelastic import NeoHookean, element_lame

    physics = resolve_physics(params, config.replaced(effects=({"name": "large_deformation"},)))
    pm = mesh_phantom(params, config.mesh_refinement)
    body = build_body(pm, physics, config.element_order, stiffness=False)
    return pm, body, NeoHookean(body.basis, *element_lame(pm, physics))


def kernels(case: str, repeats: int) -> dict:
    pm, body, material = _neo_hookean(paper_cases()[case], ModelConfig())
    u = np.random.default_rng(0).normal(scale=0.01, size=(body.basis.N, 3))  # a smooth field is not needed: same cost
    ours, ref = material.internal_force(u), _einsum_internal_force(material, u)
    t_ours = _per_call(lambda: material.internal_force(u), repeats, 10)
    t_ref = _per_call(lambda: _einsum_internal_force(material, u), repeats, 10)
    return {"case": case, "elements": int(pm.mesh.t.shape[1]), "nodes_per_element": int(material.grads.shape[2]),
            "internal_force_s": t_ours, "einsum_reference_s": t_ref, "speedup": t_ref / t_ours,
            "max_rel_difference": float(np.abs(ours - ref).max() / np.abs(ref).max())}


def iteration_parts(case: str, repeats: int) -> dict:
    """Where a large-deformation run's time goes (sharp rim, rounded), each part as a ratio to a linear run just
    before it, and the substitution with the Schur block against one without it (see ``--iteration``)."""
    from threadpoolctl import ThreadpoolController

    from fem.contact_zone import contact_zone
    from fem.newton import DIM, TIME_PARTS
    from fem.linsolve import PardisoSchur

    if repeats % 2 == 0:
        raise ValueError(f"--repeats: got {repeats}; --iteration needs an odd count (it reports the median pair's run)")
    params, config = paper_cases()[case], ModelConfig()
    solve(params, config.replaced(mesh_refinement=0.3), keep_field=False)  # warm-up
    out: dict = {"case": case}
    for label, effects in (("large_deformation", ({"name": "large_deformation"},)),
                           ("large_deformation + indentor_edge", ({"name": "large_deformation"}, {"name": "indentor_edge"}))):
        runs = []
        for _ in range(repeats):
            linear = solve(params, config, keep_field=False).result.timings_s["total"]
            runs.append((solve(params, config.replaced(effects=effects), keep_field=False).result, linear))
        r, linear = sorted(runs, key=lambda run: run[0].timings_s["total"] / run[1])[len(runs) // 2]  # the median pair
        parts = {part: r.timings_s[f"newton_{part}"] for part in TIME_PARTS}
        outputs = r.effect_outputs
        out[label] = {"total_s": r.timings_s["total"], "linear_s": linear, "ratio_to_linear": r.timings_s["total"] / linear,
                      **{k: outputs[k] for k in ("newton_iterations", "substitutions", "tangent_factorizations", "step_cuts")},
                      "parts_s": parts, "parts_ratio": {k: v / linear for k, v in parts.items()},
                      "rest_ratio": (r.timings_s["total"] - sum(parts.values())) / linear,
                      "substitution_s": parts["substitutions"] / outputs["substitutions"],
                      "refactorisation_s": (parts["tangents"] + parts["factorizations"]) / outputs["tangent_factorizations"]}

    # One substitution with the Schur block (a condensed solve, the contact between doing nothing) against a solve
    # with a factor that has none, on the tangent at rest; and what the second would cost at each factorisation: the
    # zone's compliance, a solve with one right-hand side per contact DOF.
    pm, body, material = _neo_hookean(params, config)
    dofs = body.zone_dofs(contact_zone(pm, body.basis, config.element_order, config.indentation_mm))
    K = body.block_reduction(material.pattern).matrix(material.tangent_blocks(np.zeros((body.basis.N, DIM)))[0])
    b = np.random.default_rng(0).standard_normal(K.shape[0])
    unit = np.zeros((K.shape[0], dofs.size))
    unit[dofs, np.arange(dofs.size)] = 1.0
    schur, plain = PardisoSchur(K, dofs), PardisoSchur(K, np.zeros(0, dtype=np.int64))

    condensed = lambda: schur.solve_condensed(b, lambda x_s: 0.0 * x_s)  # noqa: E731
    try:
        out["solves"] = {
            "dofs": int(K.shape[0]), "contact_dofs": int(dofs.size),
            "condensed_s": _per_call(condensed, repeats, 10),
            "plain_s": _per_call(lambda: plain.solve(b), repeats, 10),
            "refactor_schur_s": _per_call(lambda: schur.refactor(K), repeats, 1),
            "refactor_plain_s": _per_call(lambda: plain.refactor(K), repeats, 1),
            "compliance_by_solves_s": _per_call(lambda: plain.solve(unit), repeats, 1),
        }
        # Whether the substitutions use both cores: the same two solves with MKL held to one thread.
        with ThreadpoolController().select(internal_api="mkl").limit(limits=1):
            out["solves"].update(condensed_one_thread_s=_per_call(condensed, repeats, 10),
                                 plain_one_thread_s=_per_call(lambda: plain.solve(b), repeats, 10))
    finally:
        schur.close()
        plain.close()
    return out


def openblas_threads(case: str, repeats: int) -> dict:
    """Each run (linear; large deformation with the sharp rim and the rounded one) with OpenBLAS held to one thread
    (``fem.threads``, the default) against OpenBLAS left at its own threads, the two back to back, their order
    alternating: the medians of the time ratios (held over free) and of the times."""
    import fem.threads

    params, config = paper_cases()[case], ModelConfig()
    solve(params, config.replaced(mesh_refinement=0.3), keep_field=False)  # warm-up
    from threadpoolctl import threadpool_info

    out: dict = {"case": case, "openblas_threads": fem.threads.OPENBLAS_THREADS,
                 "threads_free": [(lib["internal_api"], lib["num_threads"]) for lib in threadpool_info()]}
    for label, effects in (("linear", ()), ("large_deformation", ({"name": "large_deformation"},)),
                           ("large_deformation + indentor_edge", ({"name": "large_deformation"}, {"name": "indentor_edge"}))):
        runs: dict[str, list] = {"held": [], "free": []}
        for k in range(repeats):
            for mode in ("held", "free") if k % 2 == 0 else ("free", "held"):
                threads = fem.threads.OPENBLAS_THREADS if mode == "held" else None
                with mock.patch.object(fem.threads, "OPENBLAS_THREADS", threads):
                    runs[mode].append(solve(params, config.replaced(effects=effects), keep_field=False).result)
        total = {mode: [r.timings_s["total"] for r in rs] for mode, rs in runs.items()}
        out[label] = {"held_s": statistics.median(total["held"]), "free_s": statistics.median(total["free"]),
                      "ratio": statistics.median(h / f for h, f in zip(total["held"], total["free"])),
                      "max_rel_difference": max(max(_relative(a.target_motion_mm, b.target_motion_mm), _relative(a.force_n, b.force_n))
                                                for h, f in zip(runs["held"], runs["free"]) for a, b in zip(h.steps, f.steps, strict=True))}
        if effects:
            out[label]["substitution_ms"] = {mode: 1e3 * statistics.median(r.timings_s["newton_substitutions"] / r.effect_outputs["substitutions"]
                                                                           for r in rs) for mode, rs in runs.items()}
    return out


def main(case="cube_full", repeats=3, skip_naive=False) -> dict:
    params = paper_cases()[case]
    config = ModelConfig()
    result, t = _ours(params, config, repeats)
    pm = mesh_phantom(params, config.mesh_refinement)
    op = elastic_operator(pm.mesh, pm.material, 3, config.element_order)
    tic = time.perf_counter()
    for k in range(5):
        op.stiffness(*lame_parameters(np.array([0.5 * (k + 1), 0.01, 0.5]), 0.3))
    t_moduli = (time.perf_counter() - tic) / 5
    out = {
        "case": case,
        "dofs": result.dofs,
        "elements": result.elements,
        "load_steps": config.load_steps,
        "ours_s": t,
        "moduli_only_stiffness_s": t_moduli,
        "moduli_only_vs_assembly": t_moduli / t["assembly"],
    }
    if not skip_naive:
        t_asm, t_solve, n = _naive(params, config)
        per_step = t_asm + config.load_steps * t_solve
        out.update(
            naive_assembly_s=t_asm,
            naive_spsolve_s=t_solve,
            assembly_speedup=t_asm / t["assembly"],
            speedup_vs_naive_one_solve=(t_asm + t_solve) / t["total"],
            naive_per_run_s_extrapolated=per_step,
            speedup_vs_naive_per_step_extrapolated=per_step / t["total"],
        )
    return out


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--case", default="cube_full", choices=sorted(paper_cases()))
    ap.add_argument("--repeats", type=int, default=3, help="runs of each kind (odd, with --iteration)")
    ap.add_argument("--skip-naive", action="store_true")
    ap.add_argument("--effects-cost", action="store_true", help="each nonlinear effect's cost over the linear run")
    ap.add_argument("--indentation", type=float, default=6.0, help="with --effects-cost: the depth (mm)")
    ap.add_argument("--predictor-off", action="store_true", help="with --effects-cost: each large-deformation run again without "
                    "its load-step predictor (fem.newton.PREDICTOR), as a ratio to it")
    ap.add_argument("--kernels", action="store_true", help="the large deformation's internal force against its einsum reference")
    ap.add_argument("--iteration", action="store_true", help="a large-deformation Newton iteration's parts, and the runs accounted for by them")
    ap.add_argument("--openblas", action="store_true", help="each run with OpenBLAS held to one thread (fem.threads) against left free")
    a = ap.parse_args()
    if a.openblas:
        r = openblas_threads(a.case, a.repeats)
        for name, v in r.items():
            if isinstance(v, dict):
                sub = v.get("substitution_ms")
                print(f"{name}: held to {r['openblas_threads']} thread over left free, the median of {a.repeats} pairs' time ratios "
                      f"(their order alternating): {v['ratio']:.3f}; the median times {v['held_s']:.2f} s held and {v['free_s']:.2f} s free"
                      + (f"; a substitution {sub['held']:.1f} ms against {sub['free']:.1f} ms" if sub else "")
                      + f"; motion and force within {v['max_rel_difference']:.1e}")
        print(json.dumps(r))
        raise SystemExit(0)
    if a.iteration:
        r = iteration_parts(a.case, a.repeats)
        for name, v in r.items():
            if not (isinstance(v, dict) and "parts_s" in v):
                continue
            print(f"{name}: {v['total_s']:.2f} s = {v['ratio_to_linear']:.2f} x the linear run just before it (the median of "
                  f"{a.repeats} pairs; linear {v['linear_s']:.2f} s); {v['newton_iterations']} iterations, {v['substitutions']} "
                  f"substitutions ({1e3 * v['substitution_s']:.1f} ms each), {v['tangent_factorizations']} factorisations "
                  f"({v['refactorisation_s']:.2f} s each with the tangent's assembly), {v['step_cuts']} step cut(s). Of the "
                  "linear run's time:")
            print("  " + ", ".join(f"{part} {x:.2f}" for part, x in v["parts_ratio"].items()) + f", the rest {v['rest_ratio']:.2f}")
            it = v["parts_ratio"]
            alone = it["substitutions"] + it["contact"] + it["residuals"]
            one = (it["tangents"] + it["factorizations"]) / v["tangent_factorizations"]
            print(f"  the iterations alone (substitutions, contact, residuals): {alone:.2f} x; with the rest and a single "
                  f"factorisation, the least this run could cost with its iterations as they are: {alone + v['rest_ratio'] + one:.2f} x")
        w = r["solves"]
        print(f"one substitution, {w['dofs']:,} DOFs ({w['contact_dofs']} on the contact zone): {1e3 * w['condensed_s']:.1f} ms with the "
              f"Schur block against {1e3 * w['plain_s']:.1f} ms without it ({w['condensed_s'] / w['plain_s']:.2f} x); a refactorisation "
              f"{w['refactor_schur_s']:.2f} s against {w['refactor_plain_s']:.2f} s; without the Schur block the zone's compliance takes "
              f"a solve with {w['contact_dofs']} right-hand sides at each factorisation, {w['compliance_by_solves_s']:.2f} s, and each iteration two "
              f"substitutions (before the contact and after it): {2 * w['plain_s'] / w['condensed_s']:.2f} x the condensed one")
        print(f"with MKL held to one thread: {1e3 * w['condensed_one_thread_s']:.1f} ms with the Schur block "
              f"({w['condensed_one_thread_s'] / w['condensed_s']:.2f} x its time on both cores), {1e3 * w['plain_one_thread_s']:.1f} ms "
              f"without it ({w['plain_one_thread_s'] / w['plain_s']:.2f} x)" + (
                  ": the solve with a Schur block runs mostly on one thread" if w["condensed_one_thread_s"] < 1.2 * w["condensed_s"]
                  and w["plain_one_thread_s"] > 1.5 * w["plain_s"] else ""))
        print(json.dumps(r))
        raise SystemExit(0)
    if a.kernels:
        r = kernels(a.case, a.repeats)
        print(f"large deformation's internal force, {r['elements']:,} elements of {r['nodes_per_element']} nodes: "
              f"{1e3 * r['internal_force_s']:.1f} ms against the einsum and LAPACK reference's {1e3 * r['einsum_reference_s']:.1f} ms = "
              f"{r['speedup']:.2f} x (results equal to {r['max_rel_difference']:.0e})")
        print(json.dumps(r))
        raise SystemExit(0)
    if a.predictor_off and not a.effects_cost:
        ap.error("--predictor-off: only with --effects-cost")
    if a.effects_cost:
        r = effects_cost(a.case, a.repeats, a.indentation, a.predictor_off)
        for name, v in r.items():
            if isinstance(v, dict) and "total_s" in v:  # an effect's (not the linear runs' summary)
                print(f"{name}: {v['total_s']:.2f} s over {r['load_steps']} load steps to {r['indentation_mm']:g} mm = "
                      f"{v['ratio_to_linear']:.2f} x the linear run (the median ratio of {a.repeats} pairs run back to back; "
                      f"linear {v['linear_s']:.2f} s)")
                if "without_predictor" in v:
                    w = v["without_predictor"]
                    print(f"  without the predictor: {w['total_s']:.2f} s, {w['newton_iterations']} iterations and "
                          f"{w['tangent_factorizations']} factorisations against {v['newton_iterations']} and "
                          f"{v['tangent_factorizations']}: the predictor's time ratio {w['predictor_time_ratio']:.3f}; motion and "
                          f"force within {w['max_rel_difference']:.1e} at every step")
        lin = r["linear_s"]
        print(f"linear runs: median {lin['median']:.2f} s, {lin['min']:.2f} to {lin['max']:.2f} s")
        print(json.dumps(r))
        raise SystemExit(0)
    r = main(a.case, a.repeats, a.skip_naive)
    t = r["ours_s"]
    print(f"case {r['case']}: {r['dofs']:,} DOFs, {r['elements']:,} elements, {r['load_steps']} load steps")
    print("ours (median of %d): " % a.repeats + ", ".join(f"{k} {v:.2f} s" for k, v in t.items()))
    print(f"moduli-only change: stiffness in {r['moduli_only_stiffness_s']:.3f} s = {r['moduli_only_vs_assembly']:.3f} x assembly")
    if "naive_assembly_s" in r:
        print(f"naive assembly {r['naive_assembly_s']:.2f} s ({r['assembly_speedup']:.1f} x ours); naive spsolve {r['naive_spsolve_s']:.1f} s")
        print(f"speedup vs naive, one solve:          {r['speedup_vs_naive_one_solve']:.1f} x")
        print(f"speedup vs naive, one solve per step: {r['speedup_vs_naive_per_step_extrapolated']:.1f} x (extrapolated)")
    print(json.dumps(r))
