"""Peak memory of a run by part, one process per measurement (issue #11).

    python benchmarks/memory.py --levels 9     # prints one JSON line
    python benchmarks/memory.py --branching 4,4,4,4,4,4,4,4,3,4   # 1 070 421 members

The hierarchy of ``scaling.py`` (onset window, 3 increments, QDLDL,
``store="history"``); the resident set (current and peak, MB) after building
the scene, after compiling the model, after setting up the ``Problem``
(sparsity pattern, DOF maps; its build is a transient peak) and at the end of
the solve (the working set: member states of the iterates, tangent sources,
the factorization, line-search trials); then, under ``parts_mb``, what the
data structures hold by part (arrays, MB): scene, model, sparsity pattern,
the rest of the problem, QDLDL's factor, one evaluation, one Newton iterate,
one tangent, the stored history.
"""
import argparse
import json
import os
import resource

import common  # thread pinning before numpy

import scaling


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--levels", type=int, default=8)
    p.add_argument("--branching", default=None,
                   help="children per junction, one per level and one for the leaves "
                        "(comma list; replaces --levels): 4,4,4,4,4,4,4,4,3,4 gives "
                        "1 070 421 members")
    a = p.parse_args()
    import numpy as np

    import skfem_peel as sp
    from skfem_peel.problem import Problem

    def rss():
        """Current (VmRSS, Linux) and peak resident set, MB."""
        current = float("nan")
        try:
            with open("/proc/self/status") as f:
                for line in f:
                    if line.startswith("VmRSS:"):
                        current = int(line.split()[1]) / 1024
        except OSError:
            pass
        return dict(current=current,
                    peak=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)

    out = dict(levels=a.levels, machine=common.machine(), start=rss(),
               malloc={k: v for k, v in os.environ.items() if k.startswith("MALLOC_")})
    if a.branching:
        from skfem_peel.build import hierarchy
        b = [int(v) for v in a.branching.split(",")]
        out.update(levels=len(b) - 1, branching=b)
        scene, _ = hierarchy(len(b) - 1, branching=b, J=1.0 / float(np.prod(b)), delta=0.3)
    else:
        scene, _ = scaling.scene(a.levels, 0.1, 3)
    out["scene"] = rss()
    model = scene.compile()
    out["members"] = model.nelems
    out["model"] = rss()
    pb = Problem(model, "paper", "slack", linear_solver="qdldl")
    out["problem"] = rss()
    del pb
    res = sp.solve(model, increments=3, tension_only="slack", store="history",
                   linear_solver="qdldl")
    out["solve"] = rss()
    out["status"] = res.status
    out["parts_mb"] = parts(scene, model, res, rss)
    print(json.dumps(out))


def _arrays(obj, depth=4):
    """The NumPy arrays ``obj`` holds (attributes, dict values, sequences,
    sparse matrices; ``depth`` levels down)."""
    import numpy as np
    import scipy.sparse as sps
    if isinstance(obj, np.ndarray):
        yield obj
    elif sps.issparse(obj):
        for k in ("data", "indices", "indptr", "row", "col"):
            if hasattr(obj, k):
                yield getattr(obj, k)
    elif depth > 0:
        if isinstance(obj, dict):
            vals = obj.values()
        elif isinstance(obj, (list, tuple)):
            vals = obj if len(obj) < 100 else ()
        elif hasattr(obj, "__dict__"):
            vals = vars(obj).values()
        else:
            vals = ()
        for v in vals:
            yield from _arrays(v, depth - 1)


def _root(a):
    """The array that owns the memory of ``a`` (``a`` itself unless a view)."""
    import numpy as np
    while isinstance(a.base, np.ndarray):
        a = a.base
    return a


def _mb(*objs, skip=()):
    """MB of the distinct memory ``objs`` hold (what ``skip`` holds not
    counted; a view counts as the array it views, every array once)."""
    seen = {id(_root(a)) for o in skip for a in _arrays(o)}
    total = 0
    for o in objs:
        for a in _arrays(o):
            r = _root(a)
            if id(r) not in seen:
                seen.add(id(r))
                total += r.nbytes
    return total / 2**20


def parts(scene, model, res, rss):
    """What the data structures of a run hold, MB by part (arrays only; the
    Python strings of the names are not counted): the scene, the compiled
    model (without what it shares with the scene), the problem (the sparsity
    pattern and the rest), QDLDL's factor (the arrays ``factors()`` returns)
    and the resident set QDLDL's solver object adds when it is built (its own
    copies of the matrix, the permuted matrix and the factor, 64-bit
    indices), one evaluation and one Newton iterate (the working set holds
    two), one tangent (sources and the triangle QDLDL factors) and the stored
    history.  (Also runs on earlier versions of the package, for the
    side-by-side study.)"""
    import numpy as np
    import qdldl
    from skfem_peel.iterate import Stats, iterate
    from skfem_peel.problem import Problem, State
    pb = Problem(model, "paper", "slack", linear_solver="qdldl")
    st = State(0.0, model.X.copy(), np.zeros(model.npeel), np.zeros(model.npeel, bool),
               np.zeros(model.nelems, bool))
    it = iterate(pb, st, st.x.copy(), Stats())
    K = pb.tangent(it.x, it.ev)
    U = K.upper
    tangent = _mb(K.src, U)
    try:
        from skfem_peel.ldl import LDL          # (the compiled LDL^T, when it serves)
    except ImportError:
        LDL = None
    du, _ = pb.linear.solve_spd(K, -it.r)
    qd = pb.linear._qd
    own = LDL is not None and isinstance(qd, LDL)
    r0 = rss()["current"]
    solver = LDL(U) if own else qdldl.Solver(U, upper=True)
    qdldl_rss = rss()["current"] - r0
    del solver
    if own:                                     # its arrays: factor, pattern, work
        factor_mb = sum(a.nbytes for a in vars(qd).values()
                        if isinstance(a, np.ndarray)) / 2**20
        factor_nnz = int(qd.Lx.size)
    else:
        L, D, P = qd.factors()                  # (D and its inverse are held)
        factor_mb = (L.data.nbytes + L.indices.nbytes + L.indptr.nbytes + 2 * D.nbytes
                     + P.nbytes) / 2**20
        factor_nnz = int(L.nnz)
    ev = it.ev
    g = getattr(ev, "g", None)
    return dict(
        scene=_mb(scene), model=_mb(model, skip=(scene,)),
        pattern=_mb(pb.pattern, skip=(model,)),
        problem_rest=_mb(pb, skip=(model, pb.pattern, qd, K)),
        factor=factor_mb,
        qdldl_rss=qdldl_rss,
        evaluation=_mb(ev.ms, ev.R if g is None else g, ev.l_p, ev.active, ev.moving,
                       skip=(model, scene, pb, it.x)),
        iterate=_mb(it, skip=(model, scene, pb)),
        tangent=tangent,
        history=_mb(*[getattr(res, k) for k in res._ROWS]),
        factor_nnz=factor_nnz)


if __name__ == "__main__":
    main()
