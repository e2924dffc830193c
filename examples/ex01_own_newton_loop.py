"""ex01: the peel truss in your own scikit-fem Newton loop.

scikit-fem style: the strips are a ``MeshLine3D`` with
``ElementVector(ElementLineP1(), dim=3)``; the internal force and the tangent
are scikit-fem forms (``skfem_peel.forms``) assembled with ``asm``; the peel
fronts are a state update (the return map, eqs. 15-22) called between
assemblies; the prescribed and front DOFs are eliminated with ``condense`` and
each correction comes from ``solve``.  Nothing of ``skfem_peel.solve`` is
used, and the result matches it to 1e-10 (checked at the end, and in the test
suite) on the paper's double peel (Case III), staple pins and a stalk.

Table 1 of the paper, written out:

    for each increment n:   move the prescribed DOFs to their values at t_n
        repeat:             return map at frozen junctions -> l_p, fronts (eq. 1)
                            r = asm(internal_force), stop if |r_free| < tol
                            K = asm(tangent) + peel_tangent (eqs. 23-26)
                            dx = solve(*condense(K, -r, D=fixed))
                            x += a dx, a halved until |r_free| decreases
        l_p_n = l_p         (the converged peel lengths: history, eq. 16)

The backtracking line search on the residual norm is the one globalization
this loop needs: when several fronts start in one increment (the staple pin's
cascade) a full Newton step overshoots and the plain iteration diverges.

    python examples/ex01_own_newton_loop.py [-n INCREMENTS] [--formulation paper|consistent]
"""
import argparse
import logging

import numpy as np
from skfem import asm, condense, solve

import skfem_peel as sp
from skfem_peel import forms

logger = logging.getLogger("ex01")


def newton_loop(model, increments=20, formulation="paper", rtol=1e-13, max_iter=50):
    """Displacement-controlled path of ``model`` with scikit-fem forms.

    Converged when ``|r_free| < rtol max(EA)`` (a tolerance on the scale of
    the scene's forces).  Returns the positions ``(increments + 1, 3, nnodes)``, peel lengths
    ``(increments + 1, npeel)`` and the internal force (the reactions at the
    prescribed DOFs) ``(increments + 1, ndofs)`` of every increment.
    """
    segmented = np.nonzero(np.bincount(model.elem_strip) > 1)[0]
    if segmented.size:
        raise ValueError(f"{model.describe_strip(segmented[0])} has segments > 1: the "
                         "interior nodes of an unloaded strip are held only by the "
                         "tangent's floor, and this plain Newton loop with a residual "
                         "line search cannot start from there (skfem_peel.solve's "
                         "globalization does); the forms themselves hold for segmented "
                         "strips")
    finite = np.nonzero(np.isfinite(model.bonded))[0]
    if finite.size:
        raise ValueError(f"{model.describe_strip(model.peel_strip[finite[0]])} has a "
                         "finite bonded_length: this loop does not detach strips (locating "
                         "a detachment within an increment is skfem_peel.solve's stepping); "
                         "pass forms.return_map(..., detached=...) in a loop that does")
    basis = forms.basis(model)
    fixed = np.setdiff1d(np.arange(basis.N), model.free_dofs)    # prescribed + fronts
    EA = model.E * model.A
    floor = 1e-8 * float(np.min(EA))                              # as solve(): flat starts
    tol = rtol * float(np.max(EA))
    X = np.empty(basis.N)
    X[model.dof] = model.X
    xv = X.copy()
    l_p_n = np.zeros(model.npeel)

    def evaluate(xv, l_p0):
        """Return map at the junctions of ``xv``, then the internal force."""
        st = forms.return_map(model, xv[model.dof], l_p_n, formulation, l_p0=l_p0)
        w = forms.data(model, basis, st, N_floor=floor)
        r = asm(forms.internal_force, basis, **w)
        return st, w, r, np.linalg.norm(r[model.free_dofs])

    xs, lps, rs = [model.X.copy()], [l_p_n.copy()], [np.zeros(basis.N)]
    previous = xv.copy()
    for n in range(1, increments + 1):
        xv[model.presc_dofs] = (X[model.presc_dofs]
                                + model.prescribed_values(model.t_end * n / increments))
        # start from the last converged state or from the secant predictor
        # (the interior nodes of segmented strips follow the pull), whichever
        # has the smaller residual
        start = evaluate(xv, None)
        pred = xv + (xv - previous)
        pred[fixed] = xv[fixed]
        trial = evaluate(pred, None)
        previous = xv.copy()
        if trial[3] < start[3]:
            xv, start = pred, trial
        st, w, r, res = start
        for it in range(max_iter):
            if res < tol:
                break
            K = asm(forms.tangent, basis, **w) + forms.peel_tangent(model, st, formulation)
            dx = solve(*condense(K, -r, D=fixed))
            a = 1.0
            while True:                                   # backtracking on |r_free|
                trial = evaluate(xv + a * dx, st.l_p)
                if trial[3] < (1.0 - 1e-4 * a) * res:     # (never a NaN)
                    break
                a *= 0.5
                if a < 1e-4:
                    raise RuntimeError(f"increment {n}: the line search found no "
                                       f"decrease of |r_free| = {res:.3g}")
            xv = xv + a * dx
            st, w, r, res = trial
            xv[model.dof] = st.x                          # the fronts the return map moved
        else:
            raise RuntimeError(f"increment {n}: no convergence ({res:.3g})")
        lam_e = np.linalg.norm(np.diff(st.x[:, model.t], axis=1)[:, 0], axis=0) / (
            model.l0 * st.lambda_p)
        if not np.all(np.isfinite(st.x)) or lam_e.max() > np.e ** 2:
            raise RuntimeError(f"increment {n}: a member reached lambda_e = "
                               f"{lam_e.max():.3g}: the iteration ran off to where the "
                               "log-strain force vanishes (not an equilibrium of interest)")
        logger.info("increment %d: %d iterations, residual %.2e", n, it, res)
        l_p_n = st.l_p
        xs.append(st.x.copy())
        lps.append(st.l_p.copy())
        rs.append(r)
    return np.array(xs), np.array(lps), np.array(rs)


def compare(scene, increments=20, formulation="paper"):
    """Largest differences to ``skfem_peel.solve`` (relative to the scene's
    size and largest reaction): positions, peel lengths, reactions."""
    model = scene.compile()
    xs, lps, rs = newton_loop(model, increments, formulation)
    ref = sp.solve(scene, increments=increments, formulation=formulation, tol=1e-12,
                   force_rtol=0.0)
    assert ref.ok, ref.message
    size = float(np.max(np.abs(model.X))) + float(np.max(np.abs(model.presc_u)))
    nodes = ref.prescribed_nodes
    R = np.stack([rs[:, model.dof[:, k]] for k in nodes], axis=2)     # (n+1, 3, k)
    scale = float(np.max(np.abs(ref.reactions)))
    return dict(positions=float(np.max(np.abs(xs - ref.positions))) / size,
                peel_length=float(np.max(np.abs(lps - ref.peel_length))) / size,
                reactions=float(np.max(np.abs(R - ref.reactions))) / scale)


#: The scenes compared: the apex of the double peel is prescribed (the return
#: map and the force form alone), the staple pin's junctions move along z
#: (BC I) or in 3-D (BC II), the stalk carries a free junction in 3-D.
SCENES = {"double peel, Case III": sp.build.double_peel("III"),
          "staple pin, BC I": sp.build.staple_pin(),
          "staple pin, BC II": sp.build.staple_pin(bc="II"),
          "stalk on three arms": sp.build.stalk(pull=(4.0, 2.0, 16.0))}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("-n", "--increments", type=int, default=20)
    p.add_argument("--formulation", default="paper", choices=("paper", "consistent"))
    a = p.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(message)s")
    worst = 0.0
    for name, (scene, _) in SCENES.items():
        err = compare(scene, a.increments, a.formulation)
        worst = max(worst, *err.values())
        print(f"{name}: largest relative difference to skfem_peel.solve: "
              + ", ".join(f"{k} {v:.1e}" for k, v in err.items()))
    print("matches skfem_peel.solve to 1e-10" if worst <= 1e-10 else "MISMATCH")
    return 0 if worst <= 1e-10 else 1


if __name__ == "__main__":
    raise SystemExit(main())
