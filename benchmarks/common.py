"""Shared helpers of the benchmarks: thread pinning, imports of the checkout,
machine description, timers and the instrumentation of skfem_peel's solver.

Import this module before numpy: it pins BLAS/OpenMP to one thread (the
benchmarks measure one core) and puts the repository root first on
``sys.path`` so the checkout's ``skfem_peel`` is the one measured.
"""
import os

for _v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS",
           "NUMEXPR_NUM_THREADS", "VECLIB_MAXIMUM_THREADS", "BLIS_NUM_THREADS"):
    os.environ[_v] = "1"
os.environ.setdefault("MPLBACKEND", "Agg")

import json  # noqa: E402
import platform  # noqa: E402
import statistics  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from contextlib import contextmanager  # noqa: E402
from pathlib import Path  # noqa: E402

HERE = Path(__file__).resolve().parent
#: The checkout whose ``skfem_peel`` is measured: this one, or the one
#: ``SKFEM_PEEL_CODE`` names (memory_study.py runs an earlier version with
#: these scripts).
ROOT = Path(os.environ.get("SKFEM_PEEL_CODE") or HERE.parent).resolve()
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))
if str(HERE) not in sys.path:
    sys.path.insert(0, str(HERE))

import numpy as np  # noqa: E402

#: Memory-bandwidth floor of one Newton iteration quoted in issue #5.
FLOOR_NS_PER_MEMBER = 60.0


def median(xs):
    return float(statistics.median(xs))


def timed(fn, repeats=3, min_time=0.0, max_repeats=50):
    """Run ``fn()`` at least ``repeats`` times (and until ``min_time`` seconds
    have been spent, at most ``max_repeats``); returns (median seconds, all
    times, last return value)."""
    times, out = [], None
    while True:
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
        if len(times) >= repeats and (sum(times) >= min_time or len(times) >= max_repeats):
            break
    return median(times), times, out


def _version(mod):
    try:
        m = __import__(mod)
    except ImportError:
        return "not installed"
    v = getattr(m, "__version__", None)
    if v is None:
        try:
            from importlib.metadata import version
            v = version(mod)
        except Exception:       # noqa: BLE001
            v = "installed (version unknown)"
    return v


def machine():
    """A dict describing the machine and the software measured."""
    cpu = platform.processor() or "unknown"
    flags = ""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                if line.startswith("flags") and not flags:
                    fl = line.split(":", 1)[1].split()
                    flags = " ".join(x for x in ("avx2", "avx512f", "fma") if x in fl)
    except OSError:
        pass
    mem = None
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemTotal"):
                    mem = round(int(line.split()[1]) / 2**20, 1)
    except OSError:
        pass
    try:
        from importlib.metadata import version
        qd = version("qdldl")
    except Exception:           # noqa: BLE001
        qd = "not installed"
    import scipy
    try:
        rev = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"],
                             capture_output=True, text=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(ROOT), "status", "--porcelain",
                                "skfem_peel"], capture_output=True, text=True).stdout.strip()
        if dirty:
            rev += " (skfem_peel/ modified)"
    except OSError:
        rev = "unknown"
    blas = "unknown"
    try:
        cfg = np.show_config(mode="dicts")
        blas = cfg["Build Dependencies"]["blas"]["name"]
    except Exception:           # noqa: BLE001
        pass
    return {
        "cpu": cpu, "cpu_flags": flags, "logical_cores": os.cpu_count(),
        "memory_GB": mem, "os": platform.platform(),
        "python": platform.python_version(), "numpy": np.__version__,
        "scipy": scipy.__version__, "scikit-fem": _version("skfem"),
        "qdldl": qd, "matplotlib": _version("matplotlib"), "blas": blas,
        "threads": "OPENBLAS/OMP/MKL_NUM_THREADS=1", "skfem_peel_commit": rev,
    }


def peak_rss_mb():
    """Peak resident set size of this process, MB (Linux: ru_maxrss in kB)."""
    import resource
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


#: glibc malloc settings for the large scaling runs: keep freed memory in the
#: heap instead of returning every large NumPy temporary to the kernel (each
#: fresh 10-100 MB array otherwise costs page faults and zeroing)
MALLOC_ENV = {"MALLOC_MMAP_MAX_": "0", "MALLOC_TRIM_THRESHOLD_": str(2 ** 36)}


def run_json(args, timeout=None, env=None):
    """Run ``python benchmarks/<script> args`` in a fresh process (own memory
    peak, no shared caches) and parse the JSON it prints on its last line;
    ``env`` adds environment variables."""
    cmd = [sys.executable] + [str(a) for a in args]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout,
                       env=dict(os.environ, **(env or {})))
    if p.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{p.stderr[-3000:]}")
    return json.loads(p.stdout.strip().splitlines()[-1])


class Instrument:
    """Time the parts of skfem_peel's Newton iteration without touching its code.

    Wraps (monkeypatches, for the duration of a ``with`` block) the functions
    ``skfem_peel.problem`` calls: the return map (eqs. 17-22), the element
    kernel (``member_state``, ``tangent_blocks``, ``peel_tangent_correction``),
    the assembly (``internal_forces``, ``Pattern.assemble`` and the gathers
    ``Tangent._gather`` that lay the values out for a solver, which run inside
    the linear solve and are moved to the assembly), the linear solve
    (``LinearSolver.solve``: factorization + solve, with QDLDL's splitting
    iteration, GMRES and SuperLU fallbacks), plus ``Problem.evaluate`` / ``Problem.tangent`` as a
    whole.  Times are summed per category; ``calls`` counts the calls.
    """

    def setup(self):
        """One-time cost: ``Problem.__init__`` (sparsity pattern, ...)."""
        return self.t.get("setup", 0.0)

    #: ``fused_evaluate``: the compiled one-call evaluation (fast extra): its
    #: return map and internal forces are counted with the kernel
    KERNEL = ("member_state", "tangent_blocks", "peel_tangent_correction", "fused_evaluate")
    ASSEMBLY = ("internal_forces", "Pattern.assemble", "Tangent.gather")

    def __init__(self, count_return_map=False):
        self.t = {}
        self.calls = {}
        self._undo = []
        self.linear_solvers = []     # every LinearSolver created (fallback counts)
        self.count_return_map = count_return_map
        self.rm_inner = []           # phi evaluations inside each return_map call

    def _wrap(self, owner, name, label):
        orig = getattr(owner, name)
        t, calls = self.t, self.calls
        t.setdefault(label, 0.0)
        calls.setdefault(label, 0)

        def wrapper(*a, **k):
            t0 = time.perf_counter()
            try:
                return orig(*a, **k)
            finally:
                t[label] += time.perf_counter() - t0
                calls[label] += 1

        setattr(owner, name, wrapper)
        self._undo.append((owner, name, orig))

    def __enter__(self):
        from skfem_peel import assembly, linsolve, peel
        from skfem_peel import problem as solver      # where the kernels are called
        if self.count_return_map:
            # count the evaluations of phi inside each return_map call
            phi_orig, rm_orig, n, per_call = peel.phi_and_slope, solver.return_map, [0], \
                self.rm_inner

            def phi_counted(*a, **k):
                n[0] += 1
                return phi_orig(*a, **k)

            def rm_counted(*a, **k):
                n[0] = 0
                try:
                    return rm_orig(*a, **k)
                finally:
                    per_call.append(n[0])

            peel.phi_and_slope = phi_counted
            solver.return_map = rm_counted
            self._undo += [(peel, "phi_and_slope", phi_orig), (solver, "return_map", rm_orig)]
        for fn in ("return_map", "member_state", "internal_forces", "peel_tangent_correction"):
            self._wrap(solver, fn, fn)
        # the tangent: Pattern.assemble_state calls tangent_blocks (NumPy
        # path; the compiled path fuses the blocks into the assembly)
        self._wrap(assembly, "tangent_blocks", "tangent_blocks")
        from skfem_peel import fast
        self._wrap(fast, "evaluate", "fused_evaluate")
        self._wrap(assembly.Pattern, "assemble_state", "Pattern.assemble")
        self._wrap(assembly.Tangent, "_gather", "Tangent.gather")
        self._wrap(linsolve.LinearSolver, "solve", "linear_solve")
        self._wrap(linsolve.LinearSolver, "solve_spd", "linear_solve")
        self._wrap(linsolve.LinearSolver, "resolve", "linear_solve")
        init, seen = linsolve.LinearSolver.__init__, self.linear_solvers

        def ls_init(obj, *a, **k):
            init(obj, *a, **k)
            seen.append(obj)

        linsolve.LinearSolver.__init__ = ls_init
        self._undo.append((linsolve.LinearSolver, "__init__", init))
        self._wrap_qdldl()
        self._wrap(solver.Problem, "evaluate", "Problem.evaluate")
        self._wrap(solver.Problem, "tangent", "Problem.tangent")
        # a tangent is assembled, or (a taut remodel of the same iterate) the
        # last one updated at the members it models taut
        self._wrap(solver.Problem, "_assemble", "Problem.assemble")
        self._wrap(solver.Problem, "_with_taut", "Problem.taut_update")
        self._wrap(solver.Problem, "__init__", "setup")
        self._wrap(solver.Problem, "mechanism_nodes", "mechanism_nodes")
        from skfem_peel import result
        self._wrap(result.Result, "_append", "store")
        return self

    def _wrap_qdldl(self):
        """Time QDLDL's constructions (ordering + symbolic analysis + one
        numeric factorization) apart from its numeric updates, so that the
        one-time symbolic analysis of a solve can be told from the per-iteration
        work (:meth:`analysis`)."""
        try:
            import qdldl
        except ImportError:
            return
        orig, t, calls = qdldl.Solver, self.t, self.calls
        for key in ("qdldl.construct", "qdldl.update"):
            t.setdefault(key, 0.0)
            calls.setdefault(key, 0)

        class Timed:
            def __init__(self, *a, **k):
                t0 = time.perf_counter()
                self._s = orig(*a, **k)
                t["qdldl.construct"] += time.perf_counter() - t0
                calls["qdldl.construct"] += 1

            def update(self, *a, **k):
                t0 = time.perf_counter()
                out = self._s.update(*a, **k)
                t["qdldl.update"] += time.perf_counter() - t0
                calls["qdldl.update"] += 1
                return out

            def __getattr__(self, name):
                return getattr(self._s, name)

        qdldl.Solver = Timed
        self._undo.append((qdldl, "Solver", orig))
        # the compiled LDL^T (skfem_peel.ldl): its construction (QDLDL's
        # ordering, symbolic analysis and first numeric factorization nested
        # in it), its numeric factorizations of every row and its partial ones
        from skfem_peel import ldl
        self._wrap(ldl.LDL, "__init__", "ldl.construct")
        self._wrap(ldl.LDL, "_factor_all", "ldl.factor")
        self._wrap(ldl.LDL, "_refactor", "ldl.refactor")

    def analysis(self):
        """One-time cost of the linear solver: QDLDL's ordering and symbolic
        analysis, estimated as its constructions' time less one numeric update
        (the mean of the run's) each; 0 with SuperLU (which has no separate
        analysis: its every factorization orders anew)."""
        own = self.calls.get("ldl.construct", 0) > 0     # (QDLDL's nested in it)
        c, u = ("ldl.construct", "ldl.factor") if own else ("qdldl.construct", "qdldl.update")
        n_c, n_u = self.calls.get(c, 0), self.calls.get(u, 0)
        if not n_c:
            return 0.0
        upd = self.t[u] / n_u if n_u else 0.0
        return max(self.t[c] - n_c * upd, 0.0)

    def factor_time(self) -> float:
        """Seconds of the numeric factorizations and constructions inside the
        linear solves (QDLDL's, or the compiled LDL^T's with QDLDL's nested)."""
        return factor_time(self.t)

    def __exit__(self, *exc):
        for owner, name, orig in reversed(self._undo):
            setattr(owner, name, orig)
        self._undo.clear()

    def snapshot(self):
        return dict(self.t)

    def split(self, total):
        """Seconds per category: kernel, assembly, linear, return map, other
        (``total`` minus the one-time setup and symbolic analysis, see
        :meth:`setup` and :meth:`analysis`)."""
        g = self.t.get
        an = self.analysis()
        total = total - g("setup", 0.0) - an
        kernel = sum(g(k, 0.0) for k in self.KERNEL)
        # Pattern.assemble includes the tangent_blocks it calls (kernel)
        assembly = sum(g(k, 0.0) for k in self.ASSEMBLY) - g("tangent_blocks", 0.0)
        linear = max(g("linear_solve", 0.0) - g("Tangent.gather", 0.0) - an, 0.0)
        rmap = g("return_map", 0.0)
        return dict(kernel=kernel, assembly=assembly, linear=linear, return_map=rmap,
                    other=max(total - kernel - assembly - linear - rmap, 0.0))


def factor_time(t) -> float:
    """:meth:`Instrument.factor_time` of the times ``t`` a run recorded."""
    g = t.get
    if g("ldl.construct", 0.0) > 0.0:
        return g("ldl.construct", 0.0) + g("ldl.factor", 0.0) + g("ldl.refactor", 0.0)
    return g("qdldl.construct", 0.0) + g("qdldl.update", 0.0)


@contextmanager
def quiet_numpy():
    with np.errstate(all="ignore"):
        yield
