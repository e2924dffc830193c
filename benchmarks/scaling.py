"""Study 2: scaling on branched hierarchies (one size and backend per process).

    python benchmarks/scaling.py --levels 6 --backend qdldl --increments 5 --du 0.1
    python benchmarks/scaling.py --levels 7 --increments 20 --formulation consistent
    python benchmarks/scaling.py --levels 7 --increments 20 --paper-first predictor

The scene is ``build.hierarchy(levels, branching=4)`` (``1 + 4 + ... + 4^levels``
strips plus ``4^(levels+1)`` peeling leaves: 341 members for 3 levels,
1 398 101 for 9) with the adhesion scaled so that the total peel force of
all leaves is the same at every size, ``J = J_total / 4^(levels+1)``
(``J_total = 1``): the load the root needs to peel the leaves is then about
one, the upper members stay at moderate strain (lambda_e < 1.3) and the
physics is the same at every N: the leaves start peeling at a root
displacement of about 0.4-0.6 whatever the size.  With the default
``J = 0.01`` the leaves of a large hierarchy never peel: the strips near the
root reach their maximum force ``E A / e`` (log strain) first.

The root is pulled up by ``increments * du`` in equal increments of ``du``
(``tension_only="slack"``: leaves that the peeling of their neighbours
unloads go slack).  The run is timed with the solver instrumented
(``common.Instrument``); per increment it records the Newton iterations and
the time in each part.  Prints one JSON line.
"""
import argparse
import json
import sys
import time

import common

import numpy as np  # noqa: E402


def scene(levels, du, increments, j_total=1.0):
    from skfem_peel.build import hierarchy
    n_leaves = 4 ** (levels + 1)
    return hierarchy(levels, branching=4, J=j_total / n_leaves, delta=du * increments)


def warm_up(backend):
    """Import and exercise every code path once (first-call costs excluded):
    with the compiled kernels in use, every one of them is loaded (or
    compiled) here — also those a tiny scene reaches only with the local
    relaxation on (it is for large scenes) or with both formulations and
    both linear solvers; :func:`compiled_kernels` lists what is loaded."""
    import os

    import skfem_peel as sp
    from skfem_peel import fast, newton
    sc, _ = scene(2, 0.1, 6)
    before = os.environ.get("SKFEM_PEEL_KERNEL")
    relax_min = newton.RELAX_MIN_NODES
    compiled = fast.mode() != "numpy" and fast.available()
    if compiled:
        os.environ["SKFEM_PEEL_KERNEL"] = "numba"      # the tiny scene: compiled path too
        newton.RELAX_MIN_NODES = 0
    try:
        sp.solve(sc, increments=6, tension_only="slack", store="history",
                 linear_solver=backend)
        if compiled:
            for formulation, solver in (("consistent", backend), ("paper", "superlu")):
                sp.solve(sc, increments=6, tension_only="slack", linear_solver=solver,
                         formulation=formulation)
            _touch_kernels(sc)
    finally:
        newton.RELAX_MIN_NODES = relax_min
        if before is None:
            os.environ.pop("SKFEM_PEEL_KERNEL", None)
        else:
            os.environ["SKFEM_PEEL_KERNEL"] = before


def _touch_kernels(sc):
    """The compiled kernels the solves may not have reached (the tangent with
    peel fronts moving, the second-order correction, nodal forces), called
    once on the junctions lifted until every front peels."""
    from skfem_peel.iterate import Stats, iterate
    from skfem_peel.problem import Problem, State
    from skfem_peel.truss import internal_forces
    m = sc.compile()
    pb = Problem(m, "paper", "slack")
    st = State(0.0, m.X.copy(), np.zeros(m.npeel), np.zeros(m.npeel, bool),
               np.zeros(m.nelems, bool))
    x = m.X.copy()
    x[2] += 2.0
    it = iterate(pb, st, x, Stats())
    assert it.ev.moving.any()
    pb.tangent(it.x, it.ev)
    pb.warm_start(it.ev, np.zeros(pb.free.size))      # (the linearized return-map start)
    # the consistent criterion's blocks go straight into the triangle
    pc = Problem(m, "consistent", "slack")
    itc = iterate(pc, st, x.copy(), Stats())
    assert itc.ev.moving.any()
    K = pc.tangent(itc.x, itc.ev)
    # the unheld junctions' scan, with the arrays the solver passes
    from skfem_peel import fast
    fast.unheld_members(itc.ev.slack, itc.ev.moving, itc.ev.detached, pc.peel_of, pc.t0,
                        pc.t1, pc.pattern.fpos, m.nnodes)
    # a factorization refactored in part (a taut remodel)
    lin = pc.linear
    lin.solve_spd(K, np.ones(pc.free.size))
    lin.solve_spd(K.add_member_blocks(np.arange(2), np.ones((2, 9))), np.ones(pc.free.size))
    # the tangent's product (the residual check of a solve the pivots do not settle)
    K @ np.ones(pc.free.size)
    # the eq. 26 blocks of the local relaxation (gathered, C-ordered front arrays)
    from skfem_peel.truss import peel_tangent_correction
    mv = np.nonzero(it.ev.moving)[0]
    Jb, dJb = m.adhesion.Jb(mv, it.ev.l_p[mv])
    peel_tangent_correction(np.take(it.x, pb.start_p[mv], axis=1),
                            np.ascontiguousarray(m.X_e[:, mv]),
                            np.ascontiguousarray(m.n_p[:, mv]), pb.l0_p[mv], it.ev.l_p[mv],
                            pb.EA_p[mv], Jb, dJb, pb.phi_fn, np.arange(mv.size), compiled=True)
    # the return map of the relaxed junctions' fronts (Relaxation.moved)
    from skfem_peel.peel import return_map
    att = np.arange(m.npeel)
    return_map(np.take(itc.x, m.t[0, m.peel_elem], axis=1), m.X_e[:, att], m.n_p[:, att],
               pc.l0_p, np.zeros(m.npeel), pc.EA_p, m.adhesion, att, pc.phi_fn,
               tension_only=True, l_p0=itc.ev.l_p, compiled=True)
    pb.second_order_forces(it.ev, np.ones(pb.free.size))
    # the members' shares of a rejected step's rise (globalization.relaxed_full_step)
    from skfem_peel.globalization import member_excess
    member_excess(pc, itc, itc, np.zeros(pc.free.size))
    for N in (it.ev.ms.N, it.ev.ms.N.copy()):          # (read-only: a type of its own)
        internal_forces(N, it.ev.ms.n, m.t, m.nnodes)
    it.ev.R


def _signatures():
    """Compiled specializations of every loaded kernel, by name."""
    from skfem_peel import fast
    k = fast._KERNELS.get("module")
    return {n: len(getattr(k, n).signatures) for n in compiled_kernels()} if k else {}


def compiled_kernels():
    """Names of the compiled kernels loaded in this process (none without numba)."""
    from skfem_peel import fast
    if not fast.available() or "module" not in fast._KERNELS:
        return []
    k = fast._KERNELS["module"]
    return sorted(name for name in dir(k)
                  if getattr(getattr(k, name), "signatures", None))


def measure(model, increments, backend, progress=False, formulation="paper"):
    import skfem_peel as sp

    incs = []
    with common.Instrument() as ins:
        last = [time.perf_counter(), ins.snapshot()]

        def cb(k, state, ev, stats):
            now, snap = time.perf_counter(), ins.snapshot()
            d = {key: snap.get(key, 0.0) - last[1].get(key, 0.0) for key in snap}
            incs.append(dict(increment=k, time=now - last[0], iterations=stats.iterations,
                             factorizations=stats.factorizations,
                             evaluations=stats.evaluations,
                             cutbacks=stats.cutbacks, peeling=int(ev.active.sum()),
                             slack=int(state.slack.sum()), parts=d))
            if progress:
                print(f"increment {k}: {stats.iterations} its, {now - last[0]:.1f} s, "
                      f"{int(ev.active.sum())} peeling, {int(state.slack.sum())} slack",
                      file=sys.stderr, flush=True)
            last[0], last[1] = time.perf_counter(), ins.snapshot()

        t0 = time.perf_counter()
        res = sp.solve(model, increments=increments, tension_only="slack", store="history",
                       linear_solver=backend, callback=cb, formulation=formulation)
        total = time.perf_counter() - t0
    its = int(sum(res.newton_iterations))
    setup = ins.setup()
    analysis = ins.analysis()        # QDLDL's ordering + symbolic analysis (once a solve)
    solve_time = total - setup
    split = ins.split(total)
    ls = ins.linear_solvers[-1] if ins.linear_solvers else None
    return dict(status=res.status, message=res.message, total=total, setup=setup,
                solve=solve_time, analysis=analysis, iterations=its,
                factorizations=int(sum(i["factorizations"] for i in incs)),
                evaluations=int(sum(i["evaluations"] for i in incs)),
                iterations_per_increment=[int(i) for i in res.newton_iterations[1:]],
                # per iteration: the one-time symbolic analysis excluded (listed
                # apart, like the setup); with it, per_iteration_all
                per_iteration=(solve_time - analysis) / max(its, 1),
                per_iteration_all=solve_time / max(its, 1),
                split_per_iteration={k: v / max(its, 1) for k, v in split.items()},
                calls={k: v for k, v in ins.calls.items()},
                times={k: v for k, v in ins.t.items()},
                backend=None if ls is None else ls.backend,
                linear_calls=None if ls is None else ls.calls,
                fallbacks=None if ls is None else ls.fallbacks,
                peeled_end=int(np.sum(res.peel_length[-1] > 0)),
                force_end=float(res.reaction(0)[-1, 2]),
                increments_detail=incs)


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--levels", type=int, required=True)
    ap.add_argument("--backend", default="auto")
    ap.add_argument("--increments", type=int, default=5)
    ap.add_argument("--du", type=float, default=0.1)
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--j-total", type=float, default=1.0)
    ap.add_argument("--progress", action="store_true", help="per increment, on stderr")
    ap.add_argument("--formulation", default="paper", choices=("paper", "consistent"))
    ap.add_argument("--paper-first", default=None, choices=("auto", "predictor", "consistent"),
                    help="where the paper formulation's Newton iteration starts "
                         "(skfem_peel.newton.PAPER_FIRST; default: the package's)")
    a = ap.parse_args(argv)
    if a.paper_first is not None:
        from skfem_peel import newton
        newton.PAPER_FIRST = a.paper_first
    rss0 = common.peak_rss_mb()
    warm_up(a.backend)
    rss_warm = common.peak_rss_mb()
    t0 = time.perf_counter()
    sc, info = scene(a.levels, a.du, a.increments, a.j_total)
    t_build = time.perf_counter() - t0
    t0 = time.perf_counter()
    model = sc.compile()
    t_compile = time.perf_counter() - t0
    rss_model = common.peak_rss_mb()
    loaded = _signatures()
    runs = [measure(model, a.increments, a.backend, a.progress, a.formulation)
            for _ in range(a.repeats)]
    after = _signatures()
    # kernels compiled (or read from numba's cache) inside the timed runs: a
    # first-call cost the warm-up should have taken (none expected)
    jit_in_runs = sorted(k for k in after if after[k] != loaded.get(k))
    best = sorted(runs, key=lambda r: r["solve"])[len(runs) // 2]     # the median run
    out = dict(levels=a.levels, backend=a.backend, formulation=a.formulation,
               increments=a.increments, du=a.du,
               j_total=a.j_total, members=int(model.nelems), strips=int(info["n_members"]),
               leaves=int(model.npeel), free_dofs=int(model.free_dofs.size),
               t_build=t_build, t_compile=t_compile, repeats=a.repeats,
               solve_times=[r["solve"] for r in runs],
               rss_start_mb=rss0, rss_after_warmup_mb=rss_warm, rss_model_mb=rss_model,
               rss_peak_mb=common.peak_rss_mb(), jit_in_runs=jit_in_runs, median_run=best)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
