"""Peak memory of a run by part, one process per measurement (issue #11).

    python benchmarks/memory.py --levels 9     # prints one JSON line

The hierarchy of ``scaling.py`` (onset window, 3 increments, QDLDL,
``store="history"``); the resident set (current and peak, MB) after building
the scene, after compiling the model, after setting up the ``Problem``
(sparsity pattern, DOF maps; its build is a transient peak) and at the end of
the solve (the working set: member states of the iterates, tangent sources,
the factorization, line-search trials).
"""
import argparse
import json
import resource

import common  # thread pinning before numpy

import scaling


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--levels", type=int, default=8)
    a = p.parse_args()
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

    out = dict(levels=a.levels, machine=common.machine(), start=rss())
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
    print(json.dumps(out))


if __name__ == "__main__":
    main()
