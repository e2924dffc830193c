"""Global solution procedure (Table 1): displacement-controlled increments,
Newton on the free DOFs, staggered with the peel-front return map.

Within an iteration the junction positions are frozen while the return map
(eqs. 17-22) finds the peel lengths from the last converged ``l_p_n``; then
the peel fronts are frozen while the consistent tangent (eqs. 23-26) gives the
Newton correction.  An increment that fails to converge is cut in half and
retried (``max_cutbacks`` levels deep).  A strip whose peel length reaches its
bonded length detaches; the path parameter at which that happens is located
inside the increment (an event, as in ODE integrators).
"""
from dataclasses import dataclass, field, replace

import numpy as np

from .assembly import Pattern
from .element import (internal_forces, member_state, peel_tangent_correction,
                      tangent_blocks)
from .errors import SceneError, SolveError
from .linsolve import LinearSolver
from .peel import criterion, return_map


@dataclass
class State:
    """Everything that defines a configuration: the one place state lives."""
    t: float                 # load-path parameter
    x: np.ndarray            # (3, nnodes) current positions (fronts included)
    l_p: np.ndarray          # (npeel,) peel lengths
    detached: np.ndarray     # (npeel,) strips that have come off completely
    slack: np.ndarray        # (nelems,) members treated as slack (carry nothing)
    velocity: np.ndarray = None  # dx/dt over the last increment (secant predictor)

    def copy(self, **kw):
        new = State(self.t, self.x.copy(), self.l_p.copy(), self.detached.copy(),
                    self.slack.copy(), self.velocity)
        for k, v in kw.items():
            setattr(new, k, v)
        return new


@dataclass
class Evaluation:
    """Derived quantities of a state (forces, stretches, criterion)."""
    l_p: np.ndarray
    active: np.ndarray       # trial phi > 0 in this step
    moving: np.ndarray       # active and not pinned: eq. 26 applies
    ms: dict                 # member_state of every element (+ "slack" mask)
    R: np.ndarray            # (3, nnodes) internal force = applied force
    problem: object = None
    detached: np.ndarray = None

    @property
    def phi(self):
        """phi at the returned ``l_p`` (eq. 15; 0 for detached and slack
        strips), computed on first use: Newton never needs it."""
        if getattr(self, "_phi", None) is None:
            pb, m = self.problem, self.problem.model
            pe = m.peel_elem
            frozen = self.detached | self.ms["slack"][pe]
            c = np.einsum('ij,ij->j', m.n_p, self.ms["n"][:, pe])
            Jb, _ = m.adhesion.Jb(pb.all_p, self.l_p)
            self._phi = np.where(frozen, 0.0, pb.phi_fn(self.ms["lam_e"][pe], c,
                                                          pb.EA_p, Jb)[0])
        return self._phi


@dataclass
class NewtonStats:
    iterations: int
    residuals: list
    events: list = field(default_factory=list)
    cutbacks: int = 0


class Problem:
    """Precomputed data for solving one model (pattern, EA, adhesion, ...)."""

    def __init__(self, model, formulation="paper", tension_only="stop",
                 regularization=1e-8, linear_solver="auto"):
        if tension_only not in ("stop", "slack"):
            raise ValueError("tension_only must be 'stop' or 'slack'")
        self.model = m = model
        self.formulation = formulation
        self.phi_fn = criterion(formulation)
        self.slack = tension_only == "slack"
        self.EA = m.E * m.A
        self.EA_p = self.EA[m.peel_elem]
        self.l0_p = m.l0[m.peel_elem]
        self.start_p = m.t[0, m.peel_elem]
        self.all_p = np.arange(m.npeel)
        # a force far below any physical one, the same for every member
        self.N_floor = regularization * float(np.min(self.EA))
        self.free = m.free_dofs
        self.free_comp, self.free_node = _dof_comp_node(m.dof, self.free)
        self.free_nodes = np.unique(self.free_node)
        self.presc_comp, self.presc_node = _dof_comp_node(m.dof, m.presc_dofs)
        self.pattern = Pattern(m.t, m.dof, self.free, m.dof.size) if self.free.size else None
        self.finite_bond = bool(np.any(np.isfinite(m.bonded)))
        self.linear = LinearSolver(linear_solver)
        # axial stiffness scale at each free DOF (for Levenberg-Marquardt damping)
        k_ax = self.EA / m.l0
        d_node = (np.bincount(m.t[0], k_ax, minlength=m.nnodes)
                  + np.bincount(m.t[1], k_ax, minlength=m.nnodes))
        self.D = d_node[self.free_node]

    def evaluate(self, x, state, l_p0=None, semismooth=False):
        """Return map at fixed junctions, then forces (fronts moved in ``x``).

        Uses ``state.l_p`` as the converged peel lengths ``l_p_n`` and the
        state's detached set.  Slack members: with ``semismooth`` (slack mode
        only) a member is slack where its stretch is below one, the
        tension-only law ``N = max(0, EA ln(lambda_e) / lambda_e)``; otherwise
        the set ``state.slack`` is fixed.  ``l_p0`` (optional) starts the
        return map's local Newton iterations (the peel lengths of a nearby
        iterate).
        """
        m = self.model
        npeel = m.npeel
        l_p_n, detached = state.l_p, state.detached
        derive = semismooth and self.slack
        slack = None if derive else state.slack
        l_p = l_p_n.copy()
        active = np.zeros(npeel, bool)
        moving = np.zeros(npeel, bool)
        frozen = detached if derive else detached | slack[m.peel_elem]
        att = self.all_p if not frozen.any() else np.nonzero(~frozen)[0]
        if att.size:
            full = att.size == npeel
            sel = (lambda a: a) if full else (lambda a: a[..., att])
            lp_a, act_a, mov_a, _ = return_map(
                np.take(x, sel(self.start_p), axis=1), sel(m.X_e), sel(m.n_p), sel(self.l0_p),
                sel(l_p_n), sel(self.EA_p), m.adhesion, att, self.phi_fn,
                tension_only=derive, l_p0=None if l_p0 is None else sel(l_p0))
            l_p[att], active[att], moving[att] = lp_a, act_a, mov_a
        x[:, m.front_node] = m.X_e + l_p * m.n_p           # eq. 1
        lp_elem = np.zeros(m.nelems)
        lp_elem[m.peel_elem] = l_p
        off = None
        if detached.any() or (slack is not None and slack.any()):
            off = np.zeros(m.nelems, bool) if slack is None else slack.copy()
            off[m.peel_elem[detached]] = True
        ms = member_state(x, m.t, m.l0, self.EA, lp_elem, off)
        if derive:                                        # tension only, in the law
            slack = ms["lam_e"] < 1.0
            if off is not None:
                slack &= ~off
            ms["N"][slack] = 0.0
            ms["dN_dl"][slack] = 0.0
        ms["slack"] = slack
        if detached.any():
            ms["lam_e"][m.peel_elem[detached]] = 1.0      # unstressed, hanging free
        R = internal_forces(ms, m.t, m.nnodes)
        return Evaluation(l_p, active, moving, ms, R, self, detached)

    def residual(self, ev):
        return ev.R[self.free_comp, self.free_node]

    def tangent(self, x, ev):
        """Reduced tangent ``K_ff`` (an :class:`~skfem_peel.assembly.Tangent`;
        symmetric but for moving fronts under the paper's criterion)."""
        m = self.model
        k = tangent_blocks(ev.ms, self.N_floor)
        corr, nodes = None, None
        idx = np.nonzero(ev.moving)[0]
        if idx.size:
            Jb, dJb = m.adhesion.Jb(idx, ev.l_p[idx])
            sel = (slice(None), idx)
            nodes = self.start_p[idx]
            corr = peel_tangent_correction(np.take(x, nodes, axis=1), m.X_e[sel], m.n_p[sel],
                                           self.l0_p[idx], ev.l_p[idx], self.EA_p[idx], Jb,
                                           dJb, self.phi_fn, np.arange(idx.size))
        symmetric = corr is None or self.formulation == "consistent"
        return self.pattern.assemble(k, corr, nodes, symmetric)

    def place_prescribed(self, x, tau):
        m = self.model
        x[self.presc_comp, self.presc_node] = (m.X[self.presc_comp, self.presc_node]
                                               + m.prescribed_values(tau))

    def overshoot(self, state):
        """How far past its bonded length each attached strip has peeled (< 0: not)."""
        m = self.model
        return np.where(state.detached, -np.inf, state.l_p - m.bonded)

    def mechanism_nodes(self, ev):
        """Free nodes that no loaded member holds (only slack/detached/unloaded)."""
        m = self.model
        taut = (ev.ms["N"] > self.N_floor).astype(float)
        held = (np.bincount(m.t[0], taut, minlength=m.nnodes)
                + np.bincount(m.t[1], taut, minlength=m.nnodes))
        return self.free_nodes[held[self.free_nodes] == 0]


def _dof_comp_node(dof, dofs):
    """Component and node of each DOF in ``dofs`` (inverse of ``dof``)."""
    lookup = np.empty((dof.size, 2), dtype=np.int64)
    cc, nn = np.indices(dof.shape)
    lookup[dof.ravel()] = np.column_stack((cc.ravel(), nn.ravel()))
    return lookup[dofs, 0], lookup[dofs, 1]


def newton(problem, state, tau, cfg, x0=None):
    """Solve the increment ending at path parameter ``tau`` from ``state``.

    Newton on the free DOFs with a backtracking line search.  With
    ``damping`` a Levenberg-Marquardt term ``mu D`` (``D`` the axial stiffness
    ``sum EA/l0`` at each DOF) is added to the tangent when a step fails to
    lower the residual, is cut by ``max_step`` or meets a singular tangent
    (unloaded or slack members, near-mechanisms at a flat start); ``mu``
    shrinks by 10 after each step that lowers the residual and is 0 near convergence, so the
    converged state is exact and convergence is quadratic again.

    ``cfg`` carries ``tol``, ``max_iter``, ``max_step`` and ``damping``;
    ``x0`` is an optional initial guess for the positions (default: those of
    ``state``, the last converged increment, as in Table 1).
    Returns the new state, its evaluation and the Newton statistics, or
    raises :class:`SolveError` (status "diverged", "singular", "nan").
    """
    tol, max_iter, max_step, damping = cfg.tol, cfg.max_iter, cfg.max_step, cfg.damping
    # slack mode: members go slack inside the law while the set settles
    # (semismooth Newton), then the set is frozen (no chattering at lambda_e = 1)
    semi = problem.slack and cfg.semismooth > 0
    x = (state.x if x0 is None else x0).copy()
    problem.place_prescribed(x, tau)
    ev = problem.evaluate(x, state, semismooth=semi)
    if problem.pattern is None:              # every junction prescribed
        return (state.copy(t=tau, x=x, l_p=ev.l_p, slack=ev.ms["slack"].copy()), ev,
                NewtonStats(0, [0.0]))
    r = problem.residual(ev)
    res = float(np.linalg.norm(r))
    if x0 is None and state.velocity is not None and res > tol:
        # secant predictor: continue the last increment's motion; keep it if
        # it starts closer to equilibrium than the frozen junctions of Table 1
        xp = state.x + state.velocity * (tau - state.t)
        problem.place_prescribed(xp, tau)
        evp = problem.evaluate(xp, state, semismooth=semi)
        rp = problem.residual(evp)
        resp = float(np.linalg.norm(rp))
        if resp < res:
            x, ev, r, res = xp, evp, rp, resp
    residuals = [res]
    it = 0
    mu = 0.0
    MU_MIN, MU_MAX = 1e-8, 1e3
    # watchdog: full Newton steps may raise the residual for a while (up to
    # WATCH_C times the best so far, WATCH_W iterations without a new best)
    # before we go back to the best iterate and damp
    WATCH_C, WATCH_W = 100, 3
    # (used with slack members, where the active set makes the monotone line
    # search reject good Newton steps)
    watchdog = damping and problem.slack
    anchor = (res, x, ev, r)
    since_best, watch = 0, watchdog
    while not res <= tol:
        if not np.isfinite(res):
            bad = problem.free[int(np.nonzero(~np.isfinite(r))[0][0])]
            raise SolveError(f"non-finite residual at iteration {it} "
                             f"({problem.model.describe_dof(bad)})", status="nan")
        if it >= max_iter:
            res, x, ev, r = anchor
            worst = problem.model.describe_dof(problem.free[int(np.argmax(np.abs(r)))])
            raise SolveError(f"Newton did not converge in {max_iter} iterations "
                             f"(residual {res:.3e} > tol {tol:g}; largest at {worst})",
                             status="diverged")
        if semi and it >= min(cfg.semismooth, max_iter // 2):
            # freeze the slack set of the best iterate (same residual there)
            res, x, ev, r = anchor
            state = state.copy(slack=ev.ms["slack"].copy())
            semi = False
        K = problem.tangent(x, ev)
        # inexact Newton: an iterative solve needs a relative accuracy of the
        # order of the residual reduction so far (keeps the quadratic rate)
        eta = min(1e-4, max(1e-13, 1e-2 * res / residuals[0]))
        if watch and mu == 0.0:
            try:
                du = problem.linear.solve(K, -r, rtol=eta)
            except SolveError:
                du = None
            if du is not None:
                big = np.max(np.abs(du))
                if big > max_step:
                    du *= max_step / big
                xt = x.copy()
                xt[problem.free_comp, problem.free_node] += du
                evt = problem.evaluate(xt, state, ev.l_p, semi)
                rt = problem.residual(evt)
                rest = float(np.linalg.norm(rt))
                if np.isfinite(rest) and rest < WATCH_C * anchor[0]:
                    res, x, ev, r = rest, xt, evt, rt
                    residuals.append(res)
                    it += 1
                    if res < anchor[0]:
                        anchor, since_best = (res, x, ev, r), 0
                    else:
                        since_best += 1
                        if since_best >= WATCH_W:      # no progress: back to the best
                            res, x, ev, r = anchor
                            watch, since_best = False, 0
                    continue
            # the full step failed: damp from the best iterate
            res, x, ev, r = anchor
            watch = False
            K = problem.tangent(x, ev)
        while True:
            Kmu = K.shifted(mu * problem.D) if mu > 0 else K
            try:
                du = problem.linear.solve(Kmu, -r, rtol=eta)
            except SolveError as exc:
                if not damping or mu >= MU_MAX:
                    raise SolveError(f"{exc} at {_weakest(problem, K)}",
                                     status="singular") from None
                mu = max(10 * mu, MU_MIN)
                continue
            big = np.max(np.abs(du))
            clipped = big > max_step
            if clipped:
                du *= max_step / big
            cand = None
            for alpha in (1.0, 0.5, 0.25, 0.125, 0.0625):
                xt = x.copy()
                xt[problem.free_comp, problem.free_node] += alpha * du
                evt = problem.evaluate(xt, state, ev.l_p, semi)
                rt = problem.residual(evt)
                rest = float(np.linalg.norm(rt))
                if np.isfinite(rest) and (cand is None or rest < cand[0]):
                    cand = (rest, xt, evt, rt, alpha)
                if np.isfinite(rest) and rest < res:
                    break
            good = cand is not None and cand[0] < res
            if good or not damping or mu >= MU_MAX:
                if good:          # progress: trust the model more (also after a cut step,
                    # else a damping term fitted to a bad iterate stays and
                    # throttles the soft modes of near-mechanisms for good)
                    mu = 0.0 if mu <= MU_MIN else mu / 10
                break
            mu = max(10 * mu, MU_MIN)               # no decrease: damp and retry
        if cand is None:
            raise SolveError("non-finite residual after every line-search step",
                             status="nan")
        res, x, ev, r = cand[:4]
        residuals.append(res)
        it += 1
        if res < anchor[0]:
            anchor, since_best = (res, x, ev, r), 0
            watch = watchdog                         # full steps again
    return (state.copy(t=tau, x=x, l_p=ev.l_p, slack=ev.ms["slack"].copy()), ev,
            NewtonStats(it, residuals))


def _weakest(problem, K):
    """The free node whose DOF has the smallest tangent diagonal."""
    d = np.abs(K.diagonal())
    i = int(np.argmin(d))
    return problem.model.describe_dof(problem.free[i])


def _compressed(problem, ev, tol):
    """Index of the most compressed element, or None (tension only).

    A compressive force below the equilibrium tolerance is noise, not
    compression."""
    N = ev.ms["N"]
    el = int(np.argmin(N))
    if N[el] < -max(tol, 1e-12 * float(np.max(np.abs(N), initial=0.0))):
        return el
    return None


@dataclass
class Settings:
    """Newton settings of a solve."""
    tol: float = 1e-8
    max_iter: int = 25
    max_step: float = np.inf
    damping: bool = True
    semismooth: int = 10     # slack mode: iterations before the slack set is frozen


def _solve_step(problem, state, tau, cfg):
    """One Newton solve to ``tau``; in slack mode, a semismooth Newton solve
    (the slack set follows the iterates for ``cfg.semismooth`` iterations,
    then is frozen), wrapped in an active-set loop on the slack members
    (smooth Newton solves with the set fixed: compressed members join it,
    members stretched again leave it)."""
    s, ev, st = newton(problem, state, tau, cfg)
    if not problem.slack:
        return s, ev, st
    fixed = replace(cfg, semismooth=0)
    iters, residuals = st.iterations, list(st.residuals)
    for _ in range(50):
        lam = ev.ms["lam_e"]
        alive = np.ones(lam.size, bool)
        alive[problem.model.peel_elem[s.detached]] = False
        # the force each member would carry; a member at lambda_e = 1 within
        # the equilibrium tolerance is consistent either way (no cycling)
        N = problem.EA * np.log(lam) / lam
        joins = ~s.slack & alive & (N < -0.01 * cfg.tol)
        leaves = s.slack & alive & (N > 0.01 * cfg.tol)
        if not (joins.any() or leaves.any()):
            # members at lambda_e = 1 within the band are unloaded, not slack
            s.slack &= N < -0.01 * cfg.tol
            ev.ms["slack"] = s.slack.copy()
            return s, ev, NewtonStats(iters, residuals)
        trial = state.copy(slack=(s.slack | joins) & ~leaves)
        s, ev, st = newton(problem, trial, tau, fixed, x0=s.x)
        iters += st.iterations
        residuals += st.residuals
    raise SolveError("the set of slack members does not settle", status="diverged")


def _advance(problem, state, tau, cfg, depth):
    """Reach ``tau`` from ``state``: halve the step on failure, stop at
    detachment events.  Returns (state, evaluation, stats, cutbacks)."""
    try:
        s, ev, st = _solve_step(problem, state, tau, cfg)
        cuts = 0
    except SolveError:
        if depth <= 0:
            raise
        mid = 0.5 * (state.t + tau)
        s1, _, st1, c1 = _advance(problem, state, mid, cfg, depth - 1)
        s, ev, st2, c2 = _advance(problem, s1, tau, cfg, depth - 1)
        st = NewtonStats(st1.iterations + st2.iterations, st1.residuals + st2.residuals,
                         st1.events + st2.events)
        return s, ev, st, 1 + c1 + c2
    if problem.finite_bond and np.any(problem.overshoot(s) > 0):
        s_ev, st_ev = _detach(problem, state, s, tau, cfg)
        s, ev, st2, c2 = _advance(problem, s_ev, tau, cfg, depth)
        return s, ev, NewtonStats(st_ev.iterations + st2.iterations,
                                  st_ev.residuals + st2.residuals,
                                  st_ev.events + st2.events), cuts + c2
    return s, ev, st, cuts


def _detach(problem, state, s_end, tau, cfg):
    """Locate the first detachment in ``(state.t, tau)`` and detach there.

    ``h(t) = max_i (l_p_i(t) - bonded_i)`` changes sign in the step; its root
    is found with the Illinois variant of regula falsi, each evaluation a
    Newton solve from ``state``.  Returns the state just after detachment
    (re-equilibrated without the detached strips) and the stats.
    """
    m = problem.model
    ta, ha = state.t, float(np.max(problem.overshoot(state)))
    tb, hb = tau, float(np.max(problem.overshoot(s_end)))
    sb = s_end
    iters, residuals = 0, []
    side = 0
    scale = float(np.max(np.where(np.isfinite(m.bonded), m.bonded, 0.0)) + 1.0)
    for _ in range(100):
        if hb <= 1e-12 * scale or tb - ta <= 1e-15 * max(1.0, abs(tb)):
            break
        tc = (ta * hb - tb * ha) / (hb - ha)
        if not ta < tc < tb:
            tc = 0.5 * (ta + tb)
        sc, _, st = _solve_step(problem, state, tc, cfg)
        iters += st.iterations
        residuals += st.residuals
        hc = float(np.max(problem.overshoot(sc)))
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
    over = problem.overshoot(sb)
    going = np.nonzero(over >= -1e-9 * scale)[0]
    new = sb.copy()
    new.detached[going] = True
    new.l_p[going] = m.bonded[going]
    u = None
    if problem.presc_node.size:
        n0 = problem.presc_node[0]
        u = new.x[:, n0] - m.X[:, n0]
    events = [dict(kind="detached", strip=int(m.peel_strip[i]), peel_index=int(i),
                   t=float(sb.t), displacement=None if u is None else u.copy())
              for i in going]
    # re-equilibrate at the same load without the detached strips
    after, _, st = _solve_step(problem, new, sb.t, cfg)
    return after, NewtonStats(iters + st.iterations, residuals + st.residuals, events)


def solve(scene, increments=100, formulation="paper", tol=1e-8, max_iter=25,
          max_cutbacks=8, tension_only="stop", regularization=1e-8,
          damping=True, max_step=None, linear_solver="auto", store="full",
          callback=None, rtol=None):
    """Solve the displacement-controlled peeling problem of ``scene``.

    Parameters
    ----------
    scene
        A :class:`~skfem_peel.Scene` (or an already compiled model).
    increments
        Number of equal increments of the load-path parameter from 0 to its
        end (1 for a straight ramp); with ``rtol``, the fewest increments
        (the largest step is ``1 / increments`` of the path).
    rtol
        Adaptive increments (default ``None``: equal ones): the step follows
        an estimate of the error of the piecewise-linear force-displacement
        curve of the prescribed nodes, ``h2^2 |s2 - s1| / (4 (h1 + h2))``
        (slopes ``s1, s2`` over the last two steps ``h1, h2``), kept at
        ``rtol`` times the largest reaction: small steps where a front starts
        or stops (kinks), large ones on smooth stretches.  A step whose
        estimate exceeds twice the target is redone smaller
        (``Result.rejected_steps``, their Newton iterations in
        ``Result.rejected_iterations``).  A step with a detachment event is
        always accepted (the force jumps there) and the estimate starts
        afresh after it; steps are never below ``1e-9`` of the path.
    formulation
        "paper" (eq. 15, default: what the paper computes) or "consistent"
        (the energy-consistent criterion of the notes).
    tol
        Newton tolerance on the Euclidean norm of the free-DOF residual (the
        paper uses 1e-8).
    max_iter, max_cutbacks
        Newton iterations per attempt; how many times an increment may be
        halved when Newton fails.
    tension_only
        "stop": a member that ends an increment in compression stops the run
        with status "slack"; "slack": it carries no force and the run goes on.
    regularization
        Floor of the geometric stiffness, as a fraction of ``E A``, used only
        in the tangent (unloaded members at the flat start); the residual is
        exact, so converged states do not depend on it.
    damping
        Levenberg-Marquardt damping of steps that do not lower the residual
        (see :func:`newton`); it vanishes near convergence.
    max_step
        Largest nodal move of one Newton correction (default: the longest
        element), a guard against wild first iterations.
    linear_solver
        "auto" (QDLDL when installed, else SuperLU), "qdldl" or "superlu";
        see :mod:`skfem_peel.linsolve`.
    store
        "full" keeps positions and member fields of every increment;
        "history" keeps only prescribed-node data, peel lengths and statistics.
    callback
        ``callback(increment, state, evaluation, stats)`` after every increment.

    Returns
    -------
    Result
        Everything computed, also when the run stops early: ``status`` is
        "completed" or says why it stopped (with ``message``).
    """
    from .result import Result

    model = scene.compile() if hasattr(scene, "compile") else scene
    n_inc = _positive_int(increments, "increments")
    if rtol is not None and (isinstance(rtol, (bool, np.bool_))
                             or not isinstance(rtol, (int, float, np.integer, np.floating))
                             or not (np.isfinite(rtol) and 0 < rtol < 1)):
        raise SceneError(f"rtol must be a number between 0 and 1, got {rtol!r}")
    problem = Problem(model, formulation, tension_only, regularization, linear_solver)
    if max_step is None:
        max_step = float(np.max(model.l0))
    cfg = Settings(tol, max_iter, max_step, damping)
    state = State(0.0, model.X.copy(), np.zeros(model.npeel),
                  np.zeros(model.npeel, bool), np.zeros(model.nelems, bool))
    ev0 = problem.evaluate(state.x, state)
    result = Result(model, problem, store)
    result._append(state, ev0, NewtonStats(0, [0.0]), 0, np.zeros(0, np.int64))
    result.rejected_steps = 0          # adaptive steps redone smaller
    result.rejected_iterations = 0     # their Newton iterations (not in newton_iterations)

    def accept(n, previous, state, ev, stats, cuts):
        """Book a converged increment; False if the run must stop."""
        state.velocity = (state.x - previous.x) / (state.t - previous.t)
        el = None if problem.slack else _compressed(problem, ev, cfg.tol)
        if el is not None:
            result._stop("slack", f"increment {n} (t = {state.t:.6g}): "
                         f"{model.describe_elem(el)} went into compression "
                         f"(lambda_e = {ev.ms['lam_e'][el]:.6g}); tension-only members "
                         "cannot carry it (use tension_only='slack')", n)
            return False
        for e in stats.events:
            e["increment"] = n
        stats.cutbacks = cuts
        result._append(state, ev, stats, cuts, problem.mechanism_nodes(ev))
        if callback is not None:
            callback(n, state, ev, stats)
        return True

    def step(n, state, tau):
        try:
            return _advance(problem, state, tau, cfg, max_cutbacks)
        except SolveError as exc:
            result._stop(exc.status, f"increment {n} (t = {tau:.6g}): {exc}", n)
            return None

    T = model.t_end
    if rtol is None:                                     # equal increments
        taus = np.linspace(0.0, T, n_inc + 1)
        for n in range(1, n_inc + 1):
            out = step(n, state, taus[n])
            if out is None or not accept(n, state, *out):
                break
            state = out[0]
        return result
    # adaptive increments: the error of the piecewise-linear reaction curve
    # of the prescribed nodes, h2^2 |s2 - s1| / (4 (h1 + h2)) for slopes s1,
    # s2 over the last two steps h1, h2, is kept near rtol * max |F|
    presc = np.unique(problem.presc_node)
    h_max, h_min = T / n_inc, T * 1e-9
    h = min(h_max, T * 1e-5)          # the first step has no error estimate
    ts, Fs = [0.0], [ev0.R[:, presc].copy()]
    F_scale = float(np.linalg.norm(Fs[0]))
    n = 0
    while state.t < T * (1 - 1e-14):
        if n + result.rejected_steps >= MAX_ADAPTIVE_STEPS:
            result._stop("diverged", f"increment {n + 1} (t = {state.t:.6g}): more than "
                         f"{MAX_ADAPTIVE_STEPS} adaptive steps tried (rtol {rtol:g} too "
                         "small?)", n + 1)
            break
        tau = min(state.t + h, T)
        if T - tau < 0.01 * h:
            tau = T
        out = step(n + 1, state, tau)
        if out is None:
            break
        F = out[1].R[:, presc]
        h2 = tau - state.t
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
                continue
            fac = 2.0 if e == 0 else min(2.0, max(0.2, 0.9 * np.sqrt(target / e)))
        n += 1
        if not accept(n, state, *out):
            break
        state = out[0]
        if event:                        # no slope across the jump: start afresh
            ts, Fs = [], []
        ts.append(tau)
        Fs.append(F.copy())
        h = min(h_max, max(h2 * fac, h_min))
    return result


MAX_ADAPTIVE_STEPS = 100000


def _positive_int(v, what):
    if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, np.integer)) or v < 1:
        raise SceneError(f"{what} must be a positive integer, got {v!r}")
    return int(v)
