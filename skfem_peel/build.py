"""Parametric scene builders: the paper's examples and large branched networks.

Every builder returns ``(scene, info)`` where ``info`` is a dict of the node
and strip ids a user needs (the loaded node, junctions, laterals, ...).
"""
from __future__ import annotations

from typing import Optional, Sequence, Union

import numpy as np

from .scene import Scene

#: Table 2 (top) of the paper: initial arm angle theta (deg, from the
#: substrate), pull angle alpha (deg) and prescribed displacement Delta.
DOUBLE_PEEL_CASES = {"I": (90.0, 90.0, 50.0), "II": (0.0, 90.0, 50.0),
                     "III": (60.0, 45.0, 50.0 * np.sqrt(2.0))}


def double_peel(case: str = "I", E: float = 3.0, J: float = 0.01, A: float = 1.0,
                b: float = 1.0, arm_length: float = 10.0, theta: Optional[float] = None,
                alpha: Optional[float] = None, delta: Optional[float] = None,
                segments: int = 1) -> tuple[Scene, dict]:
    """V-shaped double peeling (Fig. 4, Table 2 top).

    >>> scene, info = double_peel("III")
    >>> sorted(info), scene.n_strips
    (['apex', 'arms', 'displacement'], 2)

    Two arms of length ``arm_length`` from the apex to fronts at
    ``x = -/+ arm_length cos(theta)`` peel outward along ``-/+ x``; the apex
    starts at height ``arm_length sin(theta)`` and is pulled by ``delta`` in
    the x-z plane at ``alpha`` from the substrate.  ``A`` and ``b`` are not in
    the paper: unit thickness and width.
    """
    th0, al0, de0 = DOUBLE_PEEL_CASES[case] if case is not None else (90.0, 90.0, 50.0)
    th = np.radians(th0 if theta is None else theta)
    al = np.radians(al0 if alpha is None else alpha)
    de = de0 if delta is None else delta
    scene = Scene()
    apex = scene.add_node([0.0, 0.0, _clean(arm_length * np.sin(th))], name="apex")
    arms = []
    for side, nm in ((-1.0, "left"), (1.0, "right")):
        front = [_clean(side * arm_length * np.cos(th)), 0.0, 0.0]
        arms.append(scene.add_peeling_strip(apex, front, [side, 0.0, 0.0], E=E, A=A,
                                            b=b, J=J, segments=segments, name=nm))
    U = [_clean(de * np.cos(al)), 0.0, _clean(de * np.sin(al))]
    scene.prescribe(apex, U)
    return scene, dict(apex=apex, arms=arms, displacement=np.array(U))


def stalk(E_stalk: float = 30.0, n_arms: int = 3, E: float = 3.0, A: float = 1.0,
          b: float = 1.0, J: float = 0.01,
          pull: Sequence[float] = (10.0, 5.0, 40.0)) -> tuple[Scene, dict]:
    """A stalk from a loaded point down to a free junction carrying ``n_arms``
    peeling arms of length 3 (unit width and thickness) at azimuths
    ``2.1 k``: the smallest network with a free junction.  ``E_stalk / E`` is
    the stiffness contrast (``1e8`` and ``1e-8`` are the robustness tests'
    extremes); the top is pulled by ``pull``."""
    scene = Scene()
    top = scene.add_node([2.0, 1.0, 20.0], name="top")
    j = scene.add_node([0.0, 0.0, 5.0], name="junction")
    scene.add_strip(top, j, E=E_stalk, A=A, name="stalk")
    arms = []
    for k in range(n_arms):
        d = np.array([np.cos(2.1 * k), np.sin(2.1 * k), 0.0])
        arms.append(scene.add_peeling_strip(j, 3.0 * d, d, E=E, A=A, b=b, J=J,
                                            name=f"arm{k}"))
    scene.prescribe(top, list(pull))
    return scene, dict(loaded=top, junction=j, arms=arms)


def _clean(v, eps=1e-12):
    return 0.0 if abs(v) < eps else float(v)


def staple_pin(n_pairs: int = 6, spacing: float = 15.0, lateral_length: float = 1.0,
               theta0: float = 1.0, alpha: float = 90.0, delta: float = 50.0,
               E_lateral: float = 3.0, contrast: float = 1.0, J: float = 0.01,
               A: float = 1.0, b: float = 1.0, A_backbone: Optional[float] = None,
               bc: str = "I", orientation: str = "regular", spread: float = 45.0,
               seed: Optional[int] = None, segments: int = 1, backbone_segments: int = 1,
               bonded_length: Optional[float] = None) -> tuple[Scene, dict]:
    """Staple-pin anchorage (Sect. 4.2, Fig. 8-9), as read in the notes.

    A backbone runs along the substrate through junctions ``J1..Jn`` spaced
    ``spacing`` apart along +x, at height ``lateral_length sin(theta0)``.  At
    each junction a V pair of laterals of length ``lateral_length`` runs
    sideways to fronts on the substrate, peeling outward (+y and -y).  ``J1``
    is pulled by ``delta`` at ``alpha`` from the substrate, in the x-z plane,
    away from the other junctions.

    Parameters
    ----------
    contrast
        ``E_backbone / E_lateral``.
    bc
        "I": x and y of ``J2..Jn`` held, z free; "II": ``J2..Jn`` free.
    orientation
        "regular" (laterals along +-y); "random": each lateral's in-plane
        direction and its peeling direction are turned together by a uniform
        random angle in ``[-spread, spread]`` degrees about +-y, lengths kept
        (the notes' reading of Fig. 12); "random_peel": the laterals stay
        along +-y and only their peeling directions ``n_p`` are turned by the
        same angles (the other reading of "random in-plane peeling
        directions").
    seed
        Seed of the random orientations (``numpy.random.default_rng``).
    """
    if bc not in ("I", "II"):
        raise ValueError(f"bc must be 'I' or 'II', got {bc!r}")
    if orientation not in ("regular", "random", "random_peel"):
        raise ValueError("orientation must be 'regular', 'random' or 'random_peel', "
                         f"got {orientation!r}")
    th = np.radians(theta0)
    h = _clean(lateral_length * np.sin(th))
    scene = Scene()
    xs = spacing * np.arange(n_pairs)
    junctions = scene.add_nodes(np.vstack((xs, np.zeros(n_pairs), np.full(n_pairs, h))),
                                names=[f"J{k + 1}" for k in range(n_pairs)])
    backbone = scene.add_strips(junctions[:-1], junctions[1:], E=contrast * E_lateral,
                                A=A if A_backbone is None else A_backbone,
                                segments=backbone_segments,
                                names=[f"backbone{k + 1}" for k in range(n_pairs - 1)])
    base = np.concatenate((np.full(n_pairs, np.pi / 2), np.full(n_pairs, -np.pi / 2)))
    psi = base.copy()
    if orientation != "regular":
        rng = np.random.default_rng(seed)
        psi = psi + np.radians(spread) * rng.uniform(-1.0, 1.0, psi.size)

    def unit(angle):
        d = np.vstack((np.cos(angle), np.sin(angle), np.zeros(angle.size)))
        d[np.abs(d) < 1e-15] = 0.0
        return d

    d = unit(psi)                                   # peeling directions
    strip_dir = unit(base) if orientation == "random_peel" else d
    start = np.concatenate((junctions, junctions))
    fronts = np.vstack((np.concatenate((xs, xs)), np.zeros(2 * n_pairs),
                        np.zeros(2 * n_pairs)))
    fronts[:2] += lateral_length * np.cos(th) * strip_dir[:2]
    names = [f"lateral{k + 1}{s}" for s in ("+", "-") for k in range(n_pairs)]
    laterals = scene.add_peeling_strips(start, fronts, d, E=E_lateral, A=A, b=b, J=J,
                                        segments=segments, names=names,
                                        bonded_length=bonded_length)
    al = np.radians(alpha)
    U = [_clean(-delta * np.cos(al)), 0.0, _clean(delta * np.sin(al))]
    scene.prescribe(junctions[0], U)
    if bc == "I":
        for j in junctions[1:]:
            scene.prescribe(int(j), [0.0, 0.0, None])
    return scene, dict(loaded=int(junctions[0]), junctions=junctions,
                       backbone=backbone, laterals=laterals, displacement=np.array(U))


def _frame(a):
    """Two unit vectors orthogonal to each column of ``a`` (3, n)."""
    helper = np.where(np.abs(a[0:1]) < 0.9, np.array([[1.0], [0.0], [0.0]]),
                      np.array([[0.0], [1.0], [0.0]]))
    e1 = np.cross(a.T, helper.T).T
    e1 /= np.linalg.norm(e1, axis=0)
    return e1, np.cross(a.T, e1.T).T


def hierarchy(levels: int = 3, branching: Union[int, Sequence[int]] = 3,
              height: float = 20.0, root_length: float = 4.0, cone: float = 40.0,
              jitter: float = 0.2, seed: int = 0, E_root: float = 30.0, E: float = 3.0,
              E_leaf: float = 3.0, A: float = 1.0, b: float = 1.0, J: float = 0.01,
              delta: Optional[float] = None, pull: Sequence[float] = (0.0, 0.0, 1.0),
              leaves: str = "peeling") -> tuple[Scene, dict]:
    """A branched anchorage: a loaded root strip, ``levels`` of branching
    junctions, and peeling leaves (gecko-like hierarchies, spider anchorages).
    With ``leaves="fixed"`` the leaves end at fixed points on the substrate
    instead (a tension-only elastic tree).

    The root node sits at ``height`` and its strip drops ``root_length`` to the
    first junction.  Every junction fans ``branching`` children (an int, or
    one per level plus one for the leaves) out on a cone about the direction
    of its own parent strip, at evenly spaced azimuths; the cone half-angle is
    ``cone`` degrees at the first junction and halves at every level, so a
    parent's pull lies inside the fan of its children (all taut under a
    vertical pull) and the strips keep pointing down.  Each level drops the
    same height; the last junctions carry peeling leaves whose fronts lie on
    the substrate where the leaves meet it, peeling outward along the leaves'
    in-plane direction.  Azimuths, angles and heights get a seeded relative
    ``jitter``.  The root node is pulled by ``delta`` (default ``height``)
    along ``pull``.

    Members: ``1 + B_1 + B_1 B_2 + ...`` ordinary strips plus the leaves;
    ``branching=4`` gives about 87 000 members for ``levels=7``, 350 000 for
    8 and 1.4 million for 9; ``branching=3`` 9 841 for 7 and 29 524 for 8.

    Every junction's children fan out around its parent's direction, so the
    parent's pull lies strictly inside the cone they span: the tree has no
    first-order mechanism (it carries any small pull with every member taut).
    """
    if leaves not in ("peeling", "fixed"):
        raise ValueError(f"leaves must be 'peeling' or 'fixed', got {leaves!r}")
    rng = np.random.default_rng(seed)
    br = ([int(branching)] * (levels + 1) if isinstance(branching, (int, np.integer))
          else [int(v) for v in branching])
    if len(br) != levels + 1:
        raise ValueError(f"branching needs {levels + 1} entries (one per level and "
                         f"the leaves), got {len(br)}")
    if not 0 < cone < 90:
        raise ValueError("cone must be between 0 and 90 degrees")
    z0 = height - root_length
    if z0 <= 0:
        raise ValueError("root_length must be smaller than height")
    drop = z0 / (levels + 1)
    scene = Scene()
    root = scene.add_node([0.0, 0.0, height], name="root")
    first = scene.add_node([0.0, 0.0, z0], name="junction0")
    scene.add_strip(root, first, E=E_root, A=A, name="root")
    parents, pos = np.array([first]), np.array([[0.0], [0.0], [z0]])
    axis = np.array([[0.0], [0.0], [-1.0]])

    def fan(nb, lev):
        """Unit directions of the children of every parent, jittered."""
        n = parents.size * nb
        par = np.repeat(np.arange(parents.size), nb)
        k = np.tile(np.arange(nb), parents.size)
        psi = 2 * np.pi * (k + 0.5 * (lev % 2)) / nb + jitter * (np.pi / nb) * rng.uniform(-1, 1, n)
        beta = np.radians(cone) / 2 ** lev * (1 + jitter * rng.uniform(-0.5, 0.5, n))
        e1, e2 = _frame(axis)
        d = (np.cos(beta) * axis[:, par] + np.sin(beta) * (
            np.cos(psi) * e1[:, par] + np.sin(psi) * e2[:, par]))
        return d, par

    for lev in range(levels):
        d, par = fan(br[lev], lev)
        dz = drop * (1 + jitter * rng.uniform(-0.5, 0.5, par.size))
        P = pos[:, par] + d * (dz / -d[2])
        ids = scene.add_nodes(P)
        scene.add_strips(parents[par], ids, E=E, A=A)
        parents, pos, axis = ids, P, d
    d, par = fan(br[levels], levels)
    fronts = pos[:, par] + d * (pos[2, par] / -d[2])
    fronts[2] = 0.0
    if leaves == "fixed":
        ends = scene.add_nodes(fronts)
        ids = scene.add_strips(parents[par], ends, E=E_leaf, A=A)
        for node in ends:
            scene.fix(int(node))
    else:
        out = d * np.array([[1.0], [1.0], [0.0]])
        out /= np.linalg.norm(out, axis=0)
        ids = scene.add_peeling_strips(parents[par], fronts, out, E=E_leaf, A=A, b=b, J=J)
    pull_dir = np.asarray(pull, float) / np.linalg.norm(pull)
    scene.prescribe(root, list((height if delta is None else delta) * pull_dir))
    return scene, dict(loaded=root, leaves=ids, n_members=scene.n_strips)
