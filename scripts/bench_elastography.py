"""Speed of the elastography stages on the paper's set-up, with the inverse FE against a naive baseline.

The 120 x 120 reconstruction (goal: <= 5 s on this machine) is timed beside two baselines run in the same
process: the mesh ending at the image's sides (``tissue_width_mm=0``, the paper's model and the default
before the mesh reached the tissue's width; goal: the default within 1.5x of it), and the same iterations
with scikit-fem's ``asm`` re-assembling the stiffness and SciPy's ``spsolve`` each time (what one would
write first). Also timed: the parametric fit, the whole image -> estimate
pipeline, RF displacement/strain and the DIC tracking of a 4 s recording. Writes
``runs/reports/bench_elastography.txt``.

    python scripts/bench_elastography.py [--repeats 3]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
from scipy.sparse.linalg import spsolve
from skfem import asm

from elastography.forward import Phantom2D, plane_stress_lame, plane_stress_stiffness, simulate_strain_image, solve_forward
from elastography.images import FrameStack
from elastography.inverse import InverseConfig, reconstruct, strain_problem
from elastography.pipeline import run_elastography
from elastography.rf import RFConfig, simulate_rf, strain_image_from_rf
from elastography.segment import fit_geometry
from elastography.tracking import TrackingConfig, simulate_bmode, track_target
from fem.io import atomic_write_text

OUT = Path("runs/reports/bench_elastography.txt")


def naive_iterations(image, cfg: InverseConfig, iterations: int) -> float:
    """The same fixed-point iterations, re-assembled by scikit-fem and solved by SuperLU each time."""
    prob = strain_problem(image, cfg)
    basis, op = prob.op.basis, prob.op
    nqp = basis.X.shape[1]
    u = prob._u.copy()
    E = np.ones(prob.mesh.nelements)
    t0 = time.perf_counter()
    for _ in range(iterations):
        lam, mu = plane_stress_lame(E, cfg.poisson_ratio)
        K = asm(plane_stress_stiffness, basis, lam=np.repeat(lam[:, None], nqp, 1), mu=np.repeat(mu[:, None], nqp, 1)).tocsr()
        u[op.free] = spsolve(K[op.free][:, op.free].tocsc(), -(K[op.free][:, op.fixed] @ u[op.fixed]))
        eps_z = -op.centre.interpolate(u).grad[1, 1, :, 0]
        E = E * np.exp(cfg.relaxation * np.log(np.clip(eps_z / prob.strain_data, 1e-3, 1e3)))
    return time.perf_counter() - t0


def best(fn, repeats: int) -> tuple[float, object]:
    times, out = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return min(times), out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    ph = Phantom2D()
    image = simulate_strain_image(ph, noise=0.05)
    cfg = InverseConfig()
    reconstruct(image, cfg)  # warm-up: imports, MKL
    t_rec, mmap = best(lambda: reconstruct(image, cfg), args.repeats)
    narrow = InverseConfig(tissue_width_mm=0.0)
    t_narrow, narrow_map = best(lambda: reconstruct(image, narrow), args.repeats)
    t_naive = min(naive_iterations(image, cfg, mmap.iterations) for _ in range(args.repeats))
    t_fit, _ = best(lambda: fit_geometry(image, mmap, cfg), 1)
    t_all, _ = best(lambda: run_elastography(image), 1)
    sol = solve_forward(Phantom2D(compression_mm=0.4))
    frames = simulate_rf(lambda z, x: (sol.sample(z, x)["u_axial_mm"], sol.sample(z, x)["u_lateral_mm"]), seed=1)
    t_rf, _ = best(lambda: strain_image_from_rf(frames, RFConfig()), args.repeats)
    ramp = np.clip(np.arange(128) / 32 / 3.0, 0, 1)
    stack = FrameStack(simulate_bmode(np.column_stack([0.21 * ramp, 0.55 * ramp]) / 0.09), (0.09, 0.09), 1 / 32)
    t_dic, _ = best(lambda: track_target(stack, TrackingConfig(), centre_mm=(7.2, 7.2), radius_mm=3.6), args.repeats)
    lines = [
        f"elastography benchmark (best of {args.repeats}; same process)",
        f"inverse FE 120 x 120 ({mmap.iterations} iterations): {t_rec:.2f} s   (goal <= 5 s)",
        f"  the mesh spans the tissue ({cfg.tissue_width_mm:g} mm, {cfg.elements_lateral + 2 * cfg.padding_elements} elements "
        f"across) against ending at the image's sides ({narrow_map.iterations} iterations): {t_rec:.2f} s vs {t_narrow:.2f} s "
        f"-> {t_rec / t_narrow:.2f}x   (goal <= 1.5x)",
        f"  naive baseline (skfem asm + spsolve per iteration, same iterations): {t_naive:.2f} s  -> speed-up {t_naive / t_rec:.1f}x",
        f"  per iteration: {t_rec / mmap.iterations * 1e3:.0f} ms vs {t_naive / mmap.iterations * 1e3:.0f} ms",
        f"parametric fit (6 parameters): {t_fit:.2f} s",
        f"image -> PhantomEstimate (reconstruction + fit): {t_all:.2f} s",
        f"RF -> strain ({frames.rf.shape[1]} samples x {frames.rf.shape[2]} lines): {t_rf:.2f} s",
        f"DIC tracking, 8 points, {stack.frames.shape[0]} frames (4 s at 32 fps): {t_dic:.2f} s",
    ]
    text = "\n".join(lines) + "\n"
    atomic_write_text(OUT, text)
    print(text, end="")


if __name__ == "__main__":
    main()
