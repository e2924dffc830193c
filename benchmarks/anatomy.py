"""Anatomy of the Newton iterations on the hierarchy path (issue #10 diagnostics).

    python benchmarks/anatomy.py --levels 7
    python benchmarks/anatomy.py --levels 8 --increments 20 --rejections 60

Runs the hierarchy path of ``scaling.py`` (``build.hierarchy``, 20 increments
of ``du = 0.1``, ``tension_only="slack"``) with the solver *observed*, not
changed: the line search and the energy merit's acceptance test are wrapped
to record what each Newton step did.  Prints one JSON line:

* ``steps``: per Newton step (solve, iteration; a solve is an increment or
  a retry of one): the residual before and
  after, fronts that start and stop moving over the step, members that go
  from slack to taut and back, and its class — ``wave`` (more than
  ``--wave`` front or slack changes), ``quadratic`` (residual ratio below
  0.05), ``slow`` (ratio above 0.3) or ``fast``; ``classes``: the counts.
* ``rejections``: for the first ``--rejections`` rejected full steps of the
  energy merit (consistent formulation): the energy change, its first-order
  prediction ``g . du``, the model error ``sum_e (dPhi_e - q_e)`` (``q_e``
  the second-order Taylor model of member ``e``'s reduced energy, the
  member's own share of ``g . du + 1/2 du . K du``, peel-front term of
  eq. 26 included), how many members hold 50 % and 90 % of its positive
  part, and the worst members (ordinary ``M`` or peeling ``P``; slack ``s``
  or taut ``t`` before and after the step; moving ``m`` before and after;
  ``lambda_e - 1`` before and after).

What the numbers showed is in docs/solver.md (*Many fronts starting
together*).
"""
import argparse
import json

import common  # noqa: F401  (one thread; this checkout first on sys.path)

import numpy as np  # noqa: E402


def member_model_error(problem, it, trial, step):
    """``dPhi_e - q_e`` per member for the step ``step`` (free DOFs) from
    ``it`` to ``trial``: the actual change of each member's energy (its
    adhesion included) less its second-order Taylor model at ``it`` (the
    quadratic form of :func:`skfem_peel.truss.tangent_blocks` without the
    tangent's regularization floor, which is not in the energy: so the error
    falls as ``h^3`` with the step where no kink is crossed)."""
    from skfem_peel.truss import peel_tangent_correction
    m = problem.model
    D = np.zeros((3, m.nnodes))
    D.reshape(-1)[problem.free_flat] = step
    rel = np.take(D, m.t[1], axis=1) - np.take(D, m.t[0], axis=1)
    rel[:, m.peel_elem] = -np.take(D, m.t[0, m.peel_elem], axis=1)   # the front follows l_p
    ms = it.ev.ms
    a = np.einsum('ij,ij->j', ms.n, rel)
    rr = np.einsum('ij,ij->j', rel, rel)
    q = ms.N * a + 0.5 * (ms.dN_dl * a * a + ms.N / ms.l * (rr - a * a))
    mv = np.nonzero(it.ev.moving)[0]
    if mv.size:
        Jb, dJb = m.adhesion.Jb(mv, it.ev.l_p[mv])
        corr = peel_tangent_correction(np.take(it.x, problem.start_p[mv], axis=1),
                                       m.X_e[:, mv], m.n_p[:, mv], problem.l0_p[mv],
                                       it.ev.l_p[mv], problem.EA_p[mv], Jb, dJb,
                                       problem.phi_fn, np.arange(mv.size))
        pe = m.peel_elem[mv]
        q[pe] += 0.5 * np.einsum('ie,ije,je->e', rel[:, pe], corr, rel[:, pe])
    d = trial.W - it.W
    d[m.peel_elem] += trial.A - it.A
    return d - q


def _kind(it, trial, e, peel, mv0, mv1):
    s0, s1 = it.ev.slack[e], trial.ev.slack[e]
    return dict(kind=("P" if peel[e] else "M") + ("s" if s0 else "t") + ("s" if s1 else "t")
                + ("m" if mv0[e] else "-") + ("m" if mv1[e] else "-"),
                lam_minus_1=[float(it.ev.ms.lambda_e[e] - 1), float(trial.ev.ms.lambda_e[e] - 1)])


def observe(max_rejections, wave):
    """Wrap the line search and the energy merit's test; returns the records."""
    from skfem_peel import globalization, newton
    rec = dict(steps=[], rejections=[], solve=[0])
    search = newton.line_search
    accepts = globalization.Energy.accepts

    def line_search(problem, state, it, du, merit, cfg, stats, **kw):
        if stats.iterations == 0:
            rec["solve"][0] += 1          # a new Newton solve (an increment, or its retry)
        new = search(problem, state, it, du, merit, cfg, stats, **kw)
        a, b = it.ev.moving, new.ev.moving
        sa, sb = it.ev.slack, new.ev.slack
        starts, stops = int(np.sum(~a & b)), int(np.sum(a & ~b))
        tightened, slackened = int(np.sum(sa & ~sb)), int(np.sum(~sa & sb))
        ratio = new.norm / it.norm if it.norm > 0 else 0.0
        cls = ("wave" if starts + stops + tightened + slackened > wave else
               "quadratic" if ratio < 0.05 else "slow" if ratio > 0.3 else "fast")
        rec["steps"].append(dict(solve=rec["solve"][0], iteration=stats.iterations + 1,
                                 residual=[it.norm, new.norm], starts=starts, stops=stops,
                                 slack_to_taut=tightened, taut_to_slack=slackened,
                                 cuts=stats.cuts, corrections=stats.corrections, cls=cls))
        return new

    def energy_accepts(self, it, trial, step, dec, alpha):
        ok = accepts(self, it, trial, step, dec, alpha)
        if not ok and alpha == 1.0 and dec < 0 and len(rec["rejections"]) < max_rejections:
            problem = it.ev.problem
            m = problem.model
            err = member_model_error(problem, it, trial, step)
            pos = np.where(err > 0, err, 0.0)
            order = np.argsort(pos)[::-1]
            c = np.cumsum(pos[order])
            total = float(c[-1]) if c.size else 0.0
            peel = np.zeros(m.nelems, bool)
            peel[m.peel_elem] = True
            mv0 = np.zeros(m.nelems, bool)
            mv0[m.peel_elem[it.ev.moving]] = True
            mv1 = np.zeros(m.nelems, bool)
            mv1[m.peel_elem[trial.ev.moving]] = True
            rec["rejections"].append(dict(
                solve=rec["solve"][0], energy_change=it.energy_change(trial),
                first_order=float(dec), model_error=float(np.sum(err)),
                members_50=int(np.searchsorted(c, 0.5 * total)) + 1 if total > 0 else 0,
                members_90=int(np.searchsorted(c, 0.9 * total)) + 1 if total > 0 else 0,
                slack_to_taut=int(np.sum(it.ev.slack & ~trial.ev.slack)),
                worst=[_kind(it, trial, int(e), peel, mv0, mv1) for e in order[:5]]))
        return ok

    newton.line_search = line_search
    globalization.Energy.accepts = energy_accepts
    return rec


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--levels", type=int, required=True)
    ap.add_argument("--increments", type=int, default=20)
    ap.add_argument("--du", type=float, default=0.1)
    ap.add_argument("--formulation", default="consistent", choices=("paper", "consistent"))
    ap.add_argument("--rejections", type=int, default=40,
                    help="rejected full steps whose model error is recorded")
    ap.add_argument("--wave", type=int, default=20,
                    help="front and slack changes above which a step is a 'wave' step")
    a = ap.parse_args(argv)
    import skfem_peel as sp
    from scaling import scene
    rec = observe(a.rejections, a.wave)
    sc, _ = scene(a.levels, a.du, a.increments)
    res = sp.solve(sc, increments=a.increments, tension_only="slack", store="history",
                   formulation=a.formulation)
    classes = {k: sum(s["cls"] == k for s in rec["steps"])
               for k in ("wave", "slow", "fast", "quadratic")}
    flips = {k: sum(s[k] for s in rec["steps"])
             for k in ("starts", "stops", "slack_to_taut", "taut_to_slack")}
    rej = rec["rejections"]
    print(json.dumps(dict(
        levels=a.levels, members=int(res.model.nelems),
        formulation=a.formulation, status=res.status,
        iterations=[int(v) for v in res.newton_iterations],
        factorizations=int(sum(res.factorizations)), classes=classes, flips=flips,
        rejections_recorded=len(rej),
        rejections_members_90_median=(float(np.median([r["members_90"] for r in rej]))
                                      if rej else None),
        steps=rec["steps"], rejections=rej)))


if __name__ == "__main__":
    main()
