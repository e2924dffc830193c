"""Local nonlinear relaxation of junctions (nonlinear block Gauss-Seidel).

Between global Newton steps, the junctions where the quadratic model was most
wrong — junctions held almost only by cables that go slack and taut again, or
by fronts that start and stop — are brought to their own equilibrium with
their neighbours held: for each such node the local energy (its members and
their adhesion) is minimized over its three coordinates by a batched 3x3
Newton iteration with a backtracking search, one colour class of an
independent-set colouring at a time (no two nodes of a class share a member,
so their local problems are independent).  Every local step lowers the local
and so the global energy: the relaxation cannot spoil the global iteration's
convergence, only save it iterations.
"""
import weakref

import numpy as np

from . import fast
from .truss import Geometry, MemberState, frozen, member_state, peel_tangent_correction, \
    tangent_blocks
from .peel import return_map

SIGMA = 1e-4


def priority(nodes: np.ndarray) -> np.ndarray:
    """Pseudo-random priorities of node ids (the splitmix64 finalizer, a
    bijection of the 64-bit integers: distinct for distinct ids, and nothing
    is stored)."""
    z = nodes.astype(np.uint64) + np.uint64(0x9E3779B97F4A7C15)
    with np.errstate(over="ignore"):
        z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return z ^ (z >> np.uint64(31))


def largest_move(x0: np.ndarray, x1: np.ndarray, nodes: np.ndarray) -> float:
    """The largest coordinate change of ``nodes`` from positions ``x0`` to
    ``x1`` (both ``(3, nnodes)``): a relaxation moves only its junctions.

    >>> x0 = np.zeros((3, 3)); x1 = x0.copy(); x1[2, 1] = -0.5
    >>> largest_move(x0, x1, np.array([1]))
    0.5
    """
    if nodes.size == 0:
        return 0.0
    return float(np.max(np.abs(np.take(x1, nodes, axis=1) - np.take(x0, nodes, axis=1))))


def of(problem) -> "Relaxation":
    """The local relaxation data of ``problem`` (made on first use, kept on it)."""
    rel = getattr(problem, "_relaxation", None)
    if rel is None:
        rel = problem._relaxation = Relaxation(problem)
    return rel


class Relaxation:
    """Local relaxation data of one :class:`~skfem_peel.problem.Problem`."""

    def __init__(self, problem):
        m = problem.model
        self.problem = problem
        it = np.int32 if 2 * m.nelems < 2**31 - 1 else np.int64
        ends = np.concatenate((m.t[0], m.t[1]))
        order = np.argsort(ends, kind="stable").astype(it)
        self.ptr = np.concatenate(([0], np.cumsum(np.bincount(ends, minlength=m.nnodes)))
                                  ).astype(it)
        del ends
        order[order >= m.nelems] -= it(m.nelems)
        self.members = order                       # members of node i: ptr[i]:ptr[i+1]
        self.peel_of = problem.peel_of             # element -> peeling member, -1
        # free components of every node (fixed ones are not moved)
        self.free_mask = np.zeros((3, m.nnodes), bool)
        self.free_mask[problem.free_comp, problem.free_node] = True

    def of_problem(self, problem) -> "Relaxation":
        """The same relaxation data (member lists, free components) for
        ``problem``, the same model with another criterion
        (:meth:`~skfem_peel.problem.Problem.with_criterion`)."""
        new = object.__new__(Relaxation)
        new.__dict__.update(self.__dict__)
        new.problem = problem
        return new

    @property
    def compiled(self) -> bool:
        """Whether the return maps of the local states are compiled: by the
        size of the model, not of the subset (see :func:`skfem_peel.peel.return_map`)."""
        return fast.enabled(self.problem.model.nelems)

    def colouring(self, nodes: np.ndarray) -> list:
        """Independent-set colouring of ``nodes`` (sorted, no repeats) in the
        graph of the members (no two nodes of one colour share a member),
        Jones-Plassmann with :func:`priority`: a list of node arrays, one per
        colour."""
        t = self.problem.model.t
        E, own = self._gather(nodes)
        other = t[0, E] + t[1, E] - nodes[own]            # the member's other end
        k = np.minimum(np.searchsorted(nodes, other), nodes.size - 1)
        inner = nodes[k] == other                          # an edge inside ``nodes``
        own, nbr = own[inner], k[inner]
        wn = priority(nodes)
        todo = np.ones(nodes.size, bool)
        out = []
        while todo.any():
            wu = np.where(todo, wn, np.uint64(0))
            nb = np.zeros(nodes.size, dtype=np.uint64)
            np.maximum.at(nb, own, wu[nbr])
            pick = todo & (wu > nb)
            if not pick.any():          # (only a node with priority 0 is left)
                pick[np.nonzero(todo)[0][0]] = True
            out.append(nodes[pick])
            todo &= ~pick
        return out

    def _gather(self, S):
        """Members of the nodes ``S`` and the position of their owner in ``S``."""
        cnt = self.ptr[S + 1] - self.ptr[S]
        start = np.repeat(self.ptr[S], cnt)
        offs = np.arange(cnt.sum()) - np.repeat(np.cumsum(cnt) - cnt, cnt)
        return self.members[start + offs], np.repeat(np.arange(S.size), cnt)

    def local_state(self, x, S, E, own, l_p_n, detached, l_p0, energy_only=False,
                    residual=False):
        """Member state of the members ``E`` of nodes ``S`` at positions
        ``x`` (the owners' coordinates are trial ones), their energies and the
        local gradient and 3x3 Hessian of every node of ``S``."""
        pb = self.problem
        m = pb.model
        p = self.peel_of[E]
        is_p = p >= 0
        ip = p[is_p]
        lp_e = np.zeros(E.size)
        xe = np.take(x, m.t[1, E], axis=1)
        moving = np.zeros(E.size, bool)
        attached = is_p.copy()
        if ip.size:
            live = ~detached[ip]
            attached[np.nonzero(is_p)[0][~live]] = False
            ipl = ip[live]
            if ipl.size:
                lp, act, mov, _ = return_map(
                    np.take(x, m.t[0, E[is_p][live]], axis=1), m.X_e[:, ipl], m.n_p[:, ipl],
                    pb.l0_p[ipl], l_p_n[ipl], pb.EA_p[ipl], m.adhesion, ipl, pb.phi_fn,
                    tension_only=True, l_p0=None if l_p0 is None else l_p0[ipl],
                    compiled=self.compiled)
                where = np.nonzero(is_p)[0][live]
                lp_e[where] = lp
                moving[where] = mov
                xe[:, where] = m.X_e[:, ipl] + lp * m.n_p[:, ipl]
        loc_t = np.vstack((np.arange(E.size), E.size + np.arange(E.size)))
        xx = np.hstack((np.take(x, m.t[0, E], axis=1), xe))
        off = np.zeros(E.size, bool)
        if ip.size:
            off[np.nonzero(is_p)[0][detached[ip]]] = True
        ms = member_state(xx, loc_t, m.l0[E], pb.EA[E], lp_e, off if off.any() else None)
        with np.errstate(divide="ignore", invalid="ignore"):
            W = ms.energy(pb.EA[E])
        if ip.size:
            Ad = np.zeros(E.size)
            Ad[is_p] = m.adhesion.energy_of(ip, lp_e[is_p])
            W = W + Ad
        Wn = np.bincount(own, W, minlength=S.size)
        if energy_only and not residual:
            return Wn
        # the owner is the start or the end of each member
        sign = np.where(m.t[1, E] == S[own], 1.0, -1.0)
        f = ms.N * ms.n * sign
        g = np.empty((3, S.size))
        for c in range(3):
            g[c] = np.bincount(own, f[c], minlength=S.size)
        if energy_only:                   # the merit is the local residual norm
            return np.linalg.norm(np.where(self.free_mask[:, S], g, 0.0), axis=0)
        k = tangent_blocks(ms, pb.N_floor)
        mv = np.nonzero(moving)[0]
        if mv.size:
            ipm = self.peel_of[E[mv]]
            Jb, dJb = m.adhesion.Jb(ipm, lp_e[mv])
            corr = peel_tangent_correction(
                np.take(x, m.t[0, E[mv]], axis=1),
                # (gathered C-ordered: np.take would copy the strided model arrays whole)
                np.ascontiguousarray(m.X_e[:, ipm]), np.ascontiguousarray(m.n_p[:, ipm]),
                pb.l0_p[ipm], lp_e[mv], pb.EA_p[ipm], Jb, dJb, pb.phi_fn, np.arange(mv.size),
                compiled=self.compiled)
            k[:, :, mv] += corr
        H = np.zeros((S.size, 9))
        np.add.at(H, own, k.reshape(9, -1).T)
        return Wn, g, H.reshape(-1, 3, 3)

    def moved(self, ev, x, nodes, l_p_n, detached, energies=None, inplace=False):
        """The evaluation at ``x``, which differs from the positions of
        ``ev`` only at the free ``nodes``, made from ``ev`` by evaluating
        again only the members of those nodes (their return map, forces and
        the residual's change at their ends); moves their fronts in ``x``.
        ``energies``: ``ev``'s ``(W, A)`` (member and adhesion energies), if
        known, patched the same way.  Where ``ev`` has the compiled
        evaluation's sums (:class:`~skfem_peel.problem.Sums`), so has the
        result: patched with the members' and fronts' changes (the maxima
        exact), so that no test passes over the arrays again.

        ``inplace``: ``ev``'s arrays (and ``energies``) are patched in place
        and shared by the result (no copy of a whole array): ``ev`` describes
        the new state until the returned ``undo()`` puts back the values it
        had (it is then correct again, and the result is not).  Returns
        ``(evaluation, number of members evaluated, energies or None, energy
        change or None, undo or None)`` — the energy change is ``Phi(new) -
        Phi(ev)`` member by member (where ``energies`` are given) — or None
        where a full evaluation is needed (the NumPy evaluation, which keeps
        whole member states; substrate contact; or when the members are a
        large part of all)."""
        from .problem import Evaluation           # (problem imports this module)
        pb = self.problem
        m = pb.model
        if not pb._fused or pb.contact or not ev.ms.lean:
            return None
        E = np.unique(self._gather(nodes)[0])
        if 4 * E.size > m.nelems:
            return None
        old = ev.ms
        p = self.peel_of[E]
        is_p = p >= 0
        ip = p[is_p]
        ipl = ip[~detached[ip]]
        act = mov = None
        if ipl.size:                              # the return map of their fronts
            lp, act, mov, _ = return_map(
                np.take(x, m.t[0, m.peel_elem[ipl]], axis=1), m.X_e[:, ipl], m.n_p[:, ipl],
                pb.l0_p[ipl], l_p_n[ipl], pb.EA_p[ipl], m.adhesion, ipl, pb.phi_fn,
                tension_only=True, l_p0=ev.l_p[ipl], compiled=self.compiled)
            x[:, m.front_node[ipl]] = m.X_e[:, ipl] + lp * m.n_p[:, ipl]      # eq. 1
        else:
            lp = np.zeros(0)
        live = ~detached[ip]
        lp_ip = ev.l_p[ip]                        # the peel lengths of the members' fronts
        lp_ip[live] = lp
        lp_e = np.zeros(E.size)
        lp_e[is_p] = lp_ip
        geo = old.require_geometry()
        off = None if geo.off is None else geo.off[E]
        new = member_state(x, m.t[:, E], m.l0[E], pb.EA[E], lp_e, off)
        # the residual's change at the members' ends: -N n at starts, +N n at ends
        dF = new.N * new.n - old.N[E] * geo.n(old.l[E], E)
        dW = W_E = A_ip = None
        if energies is not None:
            W_E = new.energy(pb.EA[E])
            A_ip = m.adhesion.energy_of(ip, lp_ip) if ip.size else np.zeros(0)
            W0, A0 = energies
            dW = float(np.sum(W_E - W0[E])) + float(np.sum(A_ip - A0[ip]))
        sums = None
        if ev.sums is not None:
            sums = _patched_sums(ev, geo.x, x, nodes, ipl, lp, old.N[E], old.l[E], new,
                                 energies, E, ip, W_E, A_ip)
        free_dofs = pb.pattern.free_dofs(np.unique(m.t[:, E]))
        if inplace:
            saved = [(a, idx, a[idx].copy()) for a, idx in (
                (ev.l_p, ipl), (ev.active, ipl), (ev.moving, ipl), (old.l, E), (old.N, E),
                (old.dN_dl, E), (old.slack, E), (ev.g, free_dofs))]
            if energies is not None:
                saved += [(energies[0], E, energies[0][E].copy()),
                          (energies[1], ip, energies[1][ip].copy())]

            def undo():
                for a, idx, v in saved:
                    _put(a, idx, v)
                saved.clear()
            l_p, active, moving, g = ev.l_p, ev.active, ev.moving, ev.g
            l, N, dN_dl, slack = old.l, old.N, old.dN_dl, old.slack
        else:
            undo = None
            l_p, active, moving, g = ev.l_p.copy(), ev.active.copy(), ev.moving.copy(), \
                ev.g.copy()
            l, N, dN_dl, slack = old.l.copy(), old.N.copy(), old.dN_dl.copy(), \
                old.slack.copy()
        if ipl.size:
            _put(l_p, ipl, lp)
            _put(active, ipl, act)
            _put(moving, ipl, mov)
        for a, b in ((l, new.l), (N, new.N), (dN_dl, new.dN_dl), (slack, new.slack)):
            _put(a, E, b)
        pb.member_forces(E, dF, out=g)
        if energies is not None:
            W, A = energies if inplace else (energies[0].copy(), energies[1].copy())
            _put(W, E, W_E)
            if ip.size:
                _put(A, ip, A_ip)
            energies = (W, A)
        geometry = Geometry(frozen(x), geo.t0, geo.t1, geo.l0, geo.peel_elem,
                            frozen(l_p), geo.off)
        out = Evaluation(l_p, active, moving, MemberState(frozen(l), None, None, None,
                                                           frozen(N), frozen(dN_dl),
                                                           frozen(slack), geometry),
                         None, pb, detached)
        out.g = g
        if sums is not None and sums.N_max is None:
            sums = sums._replace(N_max=float(np.max(np.abs(N), initial=0.0)))
        out.sums = sums
        if sums is not None and ev.energies is not None and energies is not None:
            out.energies = energies
        return out, E.size, energies, dW, undo

    def relaxed(self, state, it, nodes, stats, residual=False, consume=False):
        """A new iterate: ``it`` with its free ``nodes`` relaxed (the local
        member evaluations counted in ``stats.local``).  Only the members of
        the relaxed junctions are evaluated again where :meth:`moved` can
        patch ``it``'s evaluation; else in full.  ``it`` is unchanged, unless
        ``consume``: then the new iterate may share (and has patched) ``it``'s
        arrays — of ``it`` only its positions, its norm and
        ``it.energy_change(new)`` (known without a pass) may be read — and
        ``new.restore()`` gives ``it`` its values back and makes ``new``
        invalid.  (Where the energies are not known the arrays are shared
        only for the paper's criterion, whose merit is the residual norm.)"""
        from .iterate import Iterate, iterate
        pb = self.problem
        x = pb.copy_positions(it.x)
        stats.local += self.relax(x, state.l_p, state.detached, it.ev.l_p, nodes,
                                  residual=residual)
        energies = it._energies if it._energies is not None else it.ev.energies
        patch = self.moved(it.ev, x, nodes, state.l_p, state.detached, energies,
                           inplace=consume and (energies is not None or residual))
        if patch is None:
            new = iterate(pb, state, x, stats, l_p0=it.ev.l_p)
            new.restore = _nothing                # (nothing of it is shared)
            return new
        ev, n_members, energies, dW, undo = patch
        stats.local += n_members
        new = Iterate(x, ev, ev.g, ev.g, float(np.linalg.norm(ev.g)), np.zeros(0, np.int64),
                      _energies=energies)
        if dW is not None:
            it._change = (weakref.ref(new), dW)
        new.restore = undo if undo is not None else _nothing
        return new

    def ring(self, nodes: np.ndarray) -> np.ndarray:
        """``nodes`` and their neighbours (the other ends of their members)."""
        t = self.problem.model.t
        return np.unique(t[:, self._gather(nodes)[0]])

    def relax(self, x, l_p_n, detached, l_p, nodes, iterations=3, tol=0.0,
              residual=False):
        """Relax ``nodes`` (in place in ``x``); returns the number of local
        member evaluations (a cost measure).  The local merit is the local
        energy, or with ``residual`` (the paper's criterion, which has no
        energy) the norm of the local residual."""
        if nodes.size == 0:
            return 0
        if self.problem._fused:                 # the same, node by node, compiled
            return self._relax_compiled(x, l_p_n, detached, l_p, nodes, iterations, tol,
                                        residual)
        cost = 0
        for S in self.colouring(nodes):
            E, own = self._gather(S)
            fm = self.free_mask[:, S]                   # (3, |S|)
            here = None          # the local state at x, if the last trial left it there
            for k in range(iterations):
                if here is None:
                    here = self.local_state(x, S, E, own, l_p_n, detached, l_p)
                    cost += E.size
                W0, g, H = here
                here = None
                g = np.where(fm, g, 0.0)
                gn = np.linalg.norm(g, axis=0)
                if residual:
                    W0 = gn
                act = gn > tol
                if not act.any():
                    break
                # fixed components: identity rows and columns
                Hm = H.copy()
                for ci in range(3):
                    fix = ~fm[ci]
                    Hm[fix, ci, :] = 0.0
                    Hm[fix, :, ci] = 0.0
                    Hm[fix, ci, ci] = 1.0
                try:
                    d = -np.linalg.solve(Hm, g.T[:, :, None])[:, :, 0].T
                except np.linalg.LinAlgError:
                    break
                d[:, ~act] = 0.0
                slope = -gn if residual else np.einsum('ij,ij->j', g, d)
                bad = ~(slope < 0)
                d[:, bad] = 0.0
                slope[bad] = 0.0
                alpha = np.ones(S.size)
                x0 = x[:, S].copy()
                # a trial of an iteration with one after it is evaluated in full:
                # where every node takes it, it is the next iteration's state
                full = k + 1 < iterations
                for _ls in range(8):
                    x[:, S] = x0 + alpha * d
                    trial = self.local_state(x, S, E, own, l_p_n, detached, l_p,
                                             not full, residual)
                    W1 = trial if not full else (
                        np.linalg.norm(np.where(fm, trial[1], 0.0), axis=0) if residual
                        else trial[0])
                    cost += E.size
                    ok = (W1 - W0 <= SIGMA * alpha * slope) | (slope == 0)
                    if ok.all():
                        if full:
                            here = trial
                        break
                    alpha = np.where(ok, alpha, 0.5 * alpha)
                if here is None:
                    x[:, S] = x0 + np.where(ok, alpha, 0.0) * d
        return cost

    def _relax_compiled(self, x, l_p_n, detached, l_p, nodes, iterations, tol, residual):
        """:meth:`relax` in one compiled call (a uniform substrate, a plain
        criterion, a large model: see ``Problem._fused``): each node's local
        Newton iteration and search in turn, the colour classes one after the
        other, so the result is the NumPy reference's to round-off; the cost
        counts only the nodes still iterating."""
        pb = self.problem
        m = pb.model
        order = np.concatenate(self.colouring(nodes)).astype(np.int64, copy=False)   # (one type)
        Jb = m.adhesion.Jb_all(l_p_n)[0]
        y = x if x.flags.c_contiguous and x.dtype == np.float64 else np.ascontiguousarray(x, float)
        u = fast._unsigned

        def r(a, layout=False):        # read-only inputs: one specialization whoever calls
            return fast._read_only(a, a.dtype, layout)

        cost = fast._kernels().relax_nodes(
            u(order), y, r(self.free_mask), u(r(self.ptr)), u(r(self.members)), u(r(pb.t0)),
            u(r(pb.t1)), r(m.l0), r(pb.EA), r(pb.peel_of), r(m.X_e, True), r(m.n_p, True),
            r(pb.l0_p), r(pb.EA_p), r(np.asarray(Jb, dtype=float)),
            r(np.asarray(l_p_n, dtype=float)), r(detached), pb.formulation == "paper",
            r(np.zeros(m.npeel) if l_p is None else np.asarray(l_p, dtype=float)),
            l_p is not None, 1e-13, 100, float(pb.N_floor), int(iterations), float(tol),
            bool(residual), SIGMA)
        if y is not x:
            x[...] = y
        return int(cost)


def _put(a: np.ndarray, idx: np.ndarray, v) -> None:
    """``a[idx] = v`` into an array an evaluation froze (read-only again after)."""
    w = a.flags.writeable
    a.flags.writeable = True
    a[idx] = v
    a.flags.writeable = w


def _patched_sums(ev, x0, x, nodes, ipl, lp, oN, ol, new, energies, E, ip, W_E, A_ip):
    """``ev``'s sums (:class:`~skfem_peel.problem.Sums`) with the members
    ``E`` changed (old forces ``oN`` and lengths ``ol``, new state ``new``,
    new energies ``W_E``), their fronts ``ip`` (the live ones ``ipl`` at new
    peel lengths ``lp``, adhesion energies ``A_ip``) and the positions of
    ``nodes`` and those fronts (``x0`` -> ``x``).  A maximum stays exact: where
    the old one may have sat at a changed entry it is taken again over the
    whole array (``N_max``: None, for the caller's array once patched)."""
    from .problem import Sums                     # (problem imports this module)
    m = ev.problem.model
    s = ev.sums
    nN = new.N
    N_max = max(s.N_max, float(np.max(np.abs(nN), initial=0.0)))
    if oN.size and float(np.max(np.abs(oN))) >= s.N_max:
        N_max = None
    changed = np.concatenate((nodes, m.front_node[ipl]))
    x_max = max(s.x_max, float(np.max(np.abs(np.take(x, changed, axis=1)), initial=0.0)))
    if changed.size and float(np.max(np.abs(np.take(x0, changed, axis=1)))) >= s.x_max:
        x_max = float(np.max(np.abs(x)))
    E_abs = s.E_abs
    if W_E is not None and ev.energies is not None:
        W0, A0 = energies
        E_abs += (float(np.sum(np.abs(W_E))) - float(np.sum(np.abs(W0[E])))
                  + float(np.sum(np.abs(A_ip))) - float(np.sum(np.abs(A0[ip]))))
    return Sums(s.N - float(np.sum(oN)) + float(np.sum(nN)),
                s.l - float(np.sum(ol)) + float(np.sum(new.l)),
                s.l_p - float(np.sum(ev.l_p[ipl])) + float(np.sum(lp)),
                N_max, s.N_sq - float(np.dot(oN, oN)) + float(np.dot(nN, nN)),
                x_max, E_abs)


def _nothing() -> None:
    """What ``restore()`` does where the relaxed iterate shares no array."""
