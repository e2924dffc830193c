"""Increment stepping along the load path: equal or adaptive increments,
cut-backs, detachment events, and the checks that end a run.

An increment is solved by :func:`skfem_peel.newton.solve_increment`.  One
that fails (Newton did not converge) is cut in half and retried,
``max_cutbacks`` levels deep.  A strip whose peel length reaches its bonded
length detaches; the path parameter at which that happens is located inside
the increment (an event, as in ODE integrators).  A converged increment is
booked only if it is admissible: no NaN, no free node below the rigid
substrate and, with ``tension_only="stop"``, no member gone slack.
"""
import logging

import numpy as np

from .errors import SolveError
from .newton import solve_increment

logger = logging.getLogger(__name__)

#: Most steps (accepted and rejected) an adaptive solve may take.
MAX_ADAPTIVE_STEPS = 100000


def advance(problem, state, tau, cfg, depth):
    """Reach ``tau`` from ``state``: halve the step on failure, stop at
    detachment events.  Returns ``(state, evaluation, stats)``; the number of
    halvings is ``stats.cutbacks``."""
    try:
        s, ev, st = solve_increment(problem, state, tau, cfg)
    except SolveError as exc:
        if depth <= 0:
            raise
        mid = 0.5 * (state.tau + tau)
        logger.info("t = %.6g: %s; halving the step (to %.6g)", tau, exc, mid)
        s1, _, st1 = advance(problem, state, mid, cfg, depth - 1)
        s, ev, st2 = advance(problem, s1, tau, cfg, depth - 1)
        st = st1.add(st2)
        st.cutbacks += 1
        return s, ev, st
    if problem.finite_bond and np.any(problem.overshoot(s.l_p, s.detached) > 0):
        s_ev, st_ev = detach(problem, state, s, tau, cfg)
        s, ev, st2 = advance(problem, s_ev, tau, cfg, depth)
        return s, ev, st_ev.add(st2)
    return s, ev, st


def detach(problem, state, s_end, tau, cfg):
    """Locate the first detachment in ``(state.tau, tau)`` and detach there.

    ``h(t) = max_i (l_p_i(t) - bonded_i)`` changes sign in the step; its root
    is found with the Illinois variant of regula falsi, each evaluation an
    increment solved from ``state``.  Returns the state just after detachment
    (re-equilibrated without the detached strips) and the stats.
    """
    m = problem.model

    def h(s):
        return float(np.max(problem.overshoot(s.l_p, s.detached)))

    ta, ha = state.tau, h(state)
    tb, hb = tau, h(s_end)
    sb = s_end
    stats = None
    side = 0
    scale = float(np.max(np.where(np.isfinite(m.bonded), m.bonded, 0.0)) + 1.0)
    for _ in range(100):
        if hb <= 1e-12 * scale or tb - ta <= 1e-15 * max(1.0, abs(tb)):
            break
        tc = (ta * hb - tb * ha) / (hb - ha)
        if not ta < tc < tb:
            tc = 0.5 * (ta + tb)
        sc, _, st = solve_increment(problem, state, tc, cfg)
        stats = st if stats is None else stats.add(st)
        hc = h(sc)
        if hc > 0:
            tb, hb, sb = tc, hc, sc
            if side == 1:
                ha *= 0.5
            side = 1
        else:
            ta, ha = tc, hc
            if side == -1:
                hb *= 0.5
            side = -1
            if hc >= -1e-12 * scale:          # on the bonded length from below
                tb, hb, sb = tc, 0.0, sc
    over = problem.overshoot(sb.l_p, sb.detached)
    going = np.nonzero(over >= -1e-9 * scale)[0]
    new = sb.copy()
    new.detached[going] = True
    new.l_p[going] = m.bonded[going]
    u = None
    if problem.presc_node.size:
        n0 = problem.presc_node[0]
        u = new.x[:, n0] - m.X[:, n0]
    events = [dict(kind="detached", strip=int(m.peel_strip[i]), peel_index=int(i),
                   t=float(sb.tau), displacement=None if u is None else u.copy())
              for i in going]
    for e in events:
        logger.info("t = %.6g: %s detached", e["t"], m.describe_strip(e["strip"]))
    # re-equilibrate at the same load without the detached strips
    after, _, st = solve_increment(problem, new, sb.tau, cfg)
    stats = st if stats is None else stats.add(st)
    stats.events = stats.events + events
    return after, stats


def inadmissible(problem, state, ev, cfg):
    """Why a converged increment cannot be booked (status, message), or None."""
    m = problem.model
    bad = ~np.isfinite(state.x)
    if bad.any() or not np.all(np.isfinite(ev.R)) or not np.all(np.isfinite(state.l_p)):
        node = int(np.nonzero(np.any(bad, axis=0))[0][0]) if bad.any() else None
        where = m.describe_node(node) if node is not None else "a force or peel length"
        return "nan", f"non-finite result at {where}"
    nodes, h = problem.below_substrate(state.x, prescribed=True)
    if nodes.size:
        k = int(np.argmin(h))
        return "substrate", (f"{m.describe_node(nodes[k])} is prescribed below the rigid "
                             f"substrate (height {h[k]:.4g})")
    nodes, h = problem.below_substrate(state.x)
    if nodes.size:
        k = int(np.argmin(h))
        return "substrate", (f"{m.describe_node(nodes[k])} went below the rigid substrate "
                             f"(height {h[k]:.4g}; {nodes.size} node(s) below; use "
                             "substrate='contact' to keep nodes on or above it)")
    if not problem.slack:
        el = problem.compressed(ev, cfg.tol)
        if el is not None:
            lam = float(ev.ms.lambda_e[el])
            return "slack", (f"{m.describe_elem(el)} went into compression "
                             f"(lambda_e = {lam:.6g}); tension-only members cannot "
                             "carry it (use tension_only='slack')")
    return None


def run(problem, result, state, F0, cfg, increments, rtol=None, max_cutbacks=8,
        callback=None):
    """Step along the load path, booking every admissible increment in
    ``result``; stops (with a status and message in ``result``) at the first
    increment that fails or is not admissible.  ``F0``: the forces at the
    prescribed nodes (``problem.presc_nodes``) at the start."""
    model = problem.model

    def book(n, previous, s, ev, stats):
        """Book a converged increment; False if the run must stop."""
        free = problem.free_flat                            # (the predictor's DOFs)
        s.velocity = (np.take(s.x, free) - np.take(previous.x, free)) / (s.tau - previous.tau)
        why = inadmissible(problem, s, ev, cfg)
        if why is not None:
            result._stop(why[0], f"increment {n} (t = {s.tau:.6g}): {why[1]}", n)
            logger.info("stopped: %s", result.message)
            return False
        for e in stats.events:
            e["increment"] = n
        result._append(s, ev, stats, stats.cutbacks, problem.mechanism_nodes(ev))
        logger.debug("increment %d (t = %.6g): %d iterations, %d factorizations (the work "
                     "of %.1f whole ones)", n, s.tau, stats.iterations, stats.factorizations,
                     stats.factor_work)
        if callback is not None:
            callback(n, s, ev, stats)
        return True

    def step(n, s, tau):
        try:
            return advance(problem, s, tau, cfg, max_cutbacks)
        except SolveError as exc:
            result._stop(exc.status, f"increment {n} (t = {tau:.6g}): {exc}", n)
            logger.info("stopped: %s", result.message)
            return None

    T = model.t_end
    if rtol is None:                                     # equal increments
        taus = np.linspace(0.0, T, increments + 1)
        for n in range(1, increments + 1):
            out = step(n, state, taus[n])
            if out is None or not book(n, state, *out):
                break
            state, out = out[0], None        # (its evaluation is not held: memory)
        return result
    # adaptive increments: the error of the piecewise-linear reaction curve
    # of the prescribed nodes, h2^2 |s2 - s1| / (4 (h1 + h2)) for slopes s1,
    # s2 over the last two steps h1, h2, is kept near rtol * max |F|
    presc = problem.presc_nodes
    h_max, h_min = T / increments, T * 1e-9
    h = min(h_max, T * 1e-5)          # the first step has no error estimate
    ts, Fs = [0.0], [F0]
    F_scale = float(np.linalg.norm(Fs[0]))
    n = 0
    while state.tau < T * (1 - 1e-14):
        if n + result.rejected_steps >= MAX_ADAPTIVE_STEPS:
            result._stop("diverged", f"increment {n + 1} (t = {state.tau:.6g}): more than "
                         f"{MAX_ADAPTIVE_STEPS} adaptive steps tried (rtol {rtol:g} too "
                         "small?)", n + 1)
            break
        tau = min(state.tau + h, T)
        if T - tau < 0.01 * h:
            tau = T
        out = step(n + 1, state, tau)
        if out is None:
            break
        F = out[1].R[:, presc]
        h2 = tau - state.tau
        F_scale = max(F_scale, float(np.linalg.norm(F)))
        fac = 1.0
        event = bool(out[2].events)      # a strip detached: the force jumps there
        if len(ts) >= 2 and not event:
            h1 = ts[-1] - ts[-2]
            e = h2 ** 2 * float(np.linalg.norm((F - Fs[-1]) / h2 - (Fs[-1] - Fs[-2]) / h1)) / (
                4.0 * (h1 + h2))
            target = max(rtol * F_scale, 10.0 * cfg.tol)    # nothing below the tolerance
            if e > 2.0 * target and h2 > h_min * (1 + 1e-6):   # redo the step smaller
                result.rejected_steps += 1
                result.rejected_iterations += out[2].iterations
                h = max(h2 * max(0.2, 0.9 * np.sqrt(target / e)), h_min)
                logger.debug("adaptive step %.3g rejected (error %.3g > %.3g)", h2, e,
                             2 * target)
                continue
            fac = 2.0 if e == 0 else min(2.0, max(0.2, 0.9 * np.sqrt(target / e)))
        n += 1
        if not book(n, state, *out):
            break
        state, out = out[0], None
        if event:                        # no slope across the jump: start afresh
            ts, Fs = [], []
        ts.append(tau)
        Fs.append(F.copy())
        h = min(h_max, max(h2 * fac, h_min))
    return result
