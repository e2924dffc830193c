"""Adhesion energy along the peel path: constant ``J`` or a patterned profile.

A profile gives ``J(s)`` as a function of the distance ``s = l_p`` the front
has travelled from its reference position along ``n_p`` (eq. 1): a
piecewise-linear table of ``(s, J)`` pairs, where a repeated ``s`` makes a
jump (stripes of weak and strong adhesion).  ``J`` is right-continuous: at a
jump the front sees the value ahead of it, so a front that reaches a stronger
stripe stays pinned at the boundary until the criterion with the strong value
is met.  Outside the table the end values continue.
"""
import numpy as np

from .errors import SceneError
from .validate import pair_table


class Profile:
    """Piecewise-linear, right-continuous ``J(s)`` from ``(s, J)`` pairs."""

    def __init__(self, table, what="J"):
        tab = pair_table(table, what, "the J profile", "(s, J)")
        if np.any(np.diff(tab[:, 0]) < 0):
            raise SceneError(f"{what}: the J profile's s values must not decrease")
        if np.any(tab[:, 1] < 0):
            raise SceneError(f"{what}: the J profile has a negative J")
        if np.any(tab[2:, 0] == tab[:-2, 0]):
            raise SceneError(f"{what}: an s value appears more than twice in the J profile")
        self.s, self.J = tab[:, 0].copy(), tab[:, 1].copy()
        # cumulative integral of J ds at the table points
        self._cum = np.concatenate(([0.0], np.cumsum(0.5 * (self.J[1:] + self.J[:-1])
                                                     * np.diff(self.s))))

    def _segment(self, s):
        k = np.searchsorted(self.s, s, side="right") - 1      # right-continuous
        return np.clip(k, 0, max(len(self.s) - 2, 0))

    def value_and_slope(self, s):
        """``J(s)`` and ``dJ/ds`` (right derivative)."""
        s = np.asarray(s, dtype=float)
        if len(self.s) == 1:
            return np.full(s.shape, self.J[0]), np.zeros(s.shape)
        k = self._segment(s)
        ds = self.s[k + 1] - self.s[k]
        with np.errstate(divide="ignore", invalid="ignore"):
            slope = np.where(ds > 0, (self.J[k + 1] - self.J[k]) / ds, 0.0)
        inside = (s >= self.s[0]) & (s < self.s[-1])
        slope = np.where(inside, slope, 0.0)
        val = np.where(s < self.s[0], self.J[0],
                       np.where(s >= self.s[-1], self.J[-1],
                                self.J[k] + slope * (s - self.s[k])))
        return val, slope

    def _antiderivative(self, s):
        s = np.asarray(s, dtype=float)
        val, _ = self.value_and_slope(s)
        k = self._segment(s)
        inside = self._cum[k] + 0.5 * (self.J[k] + val) * (s - self.s[k])
        before = self.J[0] * (s - self.s[0])
        after = self._cum[-1] + self.J[-1] * (s - self.s[-1])
        return np.where(s < self.s[0], before, np.where(s >= self.s[-1], after, inside))

    def integral(self, s):
        """``int_0^s J ds`` (adhesion energy per unit width)."""
        return self._antiderivative(s) - self._antiderivative(0.0)

    def snap(self, lo, hi):
        """A table point in ``(lo, hi]`` (a jump the front is pinned at), else NaN."""
        k = np.searchsorted(self.s, hi, side="right") - 1
        k = np.clip(k, 0, len(self.s) - 1)
        cand = self.s[k]
        return np.where((cand > lo) & (cand <= hi), cand, np.nan)


def stripes(period, J_weak, J_strong, weak_fraction=0.5, start=0.0, n=50):
    """A profile of alternating weak/strong stripes along the peel path.

    Starting at ``s = start`` with a weak stripe of length
    ``weak_fraction * period``, then a strong one, repeated ``n`` times.
    """
    pts = []
    s = start
    for _ in range(n):
        w = s + weak_fraction * period
        pts += [(s, J_weak), (w, J_weak), (w, J_strong), (s + period, J_strong)]
        s += period
    # collapse repeated (s, J) and keep jumps as pairs of equal s
    tab = np.array(pts)
    keep = np.ones(len(tab), bool)
    keep[1:] = np.any(np.diff(tab, axis=0) != 0, axis=1)
    return Profile(tab[keep])


class Adhesion:
    """``J b`` of every peeling member, constant or profiled, vectorized."""

    def __init__(self, J, b):
        self.b = np.asarray(b, dtype=float)
        self.profiles = []
        groups = {}
        J = np.asarray(J)
        if J.dtype != object:                   # uniform substrates: no profile
            self.J_const = np.asarray(J, dtype=float)     # (shared: never written)
        else:
            self.J_const = np.zeros(len(J))
            for i, Ji in enumerate(J):
                if isinstance(Ji, Profile):
                    groups.setdefault(id(Ji), (Ji, []))[1].append(i)
                else:
                    self.J_const[i] = Ji
        self.groups = [(p, np.array(ix, dtype=np.int64)) for p, ix in groups.values()]
        self.profiled = np.zeros(len(J), bool)
        for _, ix in self.groups:
            self.profiled[ix] = True
        self.any_profile = bool(self.groups)
        self._uniform = None              # Jb_all of a uniform substrate

    def Jb_all(self, l_p):
        """:meth:`Jb` of every peeling member (no index arrays on a uniform
        substrate)."""
        if not self.any_profile:
            if self._uniform is None or self._uniform[0].shape != l_p.shape:   # (made once)
                Jb, dJb = np.broadcast_arrays(self.J_const * self.b, np.zeros(l_p.shape))
                self._uniform = (np.array(Jb), np.array(dJb))
                for a in self._uniform:
                    a.setflags(write=False)
            return self._uniform
        return self.Jb(np.arange(l_p.size), l_p)

    def Jb(self, members, l_p):
        """``J b`` and ``d(J b)/dl_p`` for peeling members ``members`` at ``l_p``."""
        Jb = self.J_const[members] * self.b[members]
        dJb = np.zeros(members.shape)
        if self.any_profile:
            for prof, ix in self.groups:
                hit = np.nonzero(np.isin(members, ix))[0]
                if hit.size:
                    v, sl = prof.value_and_slope(l_p[hit])
                    Jb[hit] = v * self.b[members[hit]]
                    dJb[hit] = sl * self.b[members[hit]]
        return Jb, dJb

    def snap(self, members, lo, hi):
        """Pinning points of profiled members inside their final brackets."""
        out = np.full(members.shape, np.nan)
        if self.any_profile:
            for prof, ix in self.groups:
                hit = np.nonzero(np.isin(members, ix))[0]
                if hit.size:
                    out[hit] = prof.snap(lo[hit], hi[hit])
        return out

    def energy_of(self, members, l_p):
        """Adhesion energy ``b int_0^{l_p} J ds`` of the peeling members
        ``members`` at their peel lengths ``l_p``."""
        E = self.J_const[members] * self.b[members] * l_p
        if self.any_profile:
            for prof, ix in self.groups:
                hit = np.nonzero(np.isin(members, ix))[0]
                if hit.size:
                    E[hit] = prof.integral(l_p[hit]) * self.b[members[hit]]
        return E

    def energy(self, l_p):
        """Adhesion energy ``b int_0^{l_p} J ds`` of every member, ``(..., npeel)``."""
        l_p = np.asarray(l_p, dtype=float)
        E = self.J_const * self.b * l_p
        for prof, ix in self.groups:
            E[..., ix] = prof.integral(l_p[..., ix]) * self.b[ix]
        return E
