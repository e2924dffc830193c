"""The ``skfem-peel`` command: ``run``, ``plot``, ``render`` and ``check``.

Exit status: 0 success; 1 the run stopped before the end of the load path
(every completed increment is on disk, the reason in ``status.json``), a
requested plot/render failed or an internal error (a bug; one line, the
traceback with ``SKFEM_PEEL_DEBUG=1``); 2 bad input (scene file, arguments, missing
run files), with one message naming the file and the key or line; 130
interrupted.
"""
import argparse
import os
import sys
from pathlib import Path

from .errors import one_line

EXIT_OK, EXIT_STOPPED, EXIT_INPUT, EXIT_INTERRUPTED = 0, 1, 2, 130


class CLIError(Exception):
    """An error reported as one line on stderr with an exit status."""

    def __init__(self, message, code=EXIT_INPUT):
        super().__init__(message)
        self.code = code


def _say(args, *msg):
    if not getattr(args, "quiet", False):
        print(*msg, file=sys.stderr)


# -- progress ----------------------------------------------------------------
class Progress:
    """``solve`` callback: a tqdm bar with the load-point reaction and how many
    fronts are peeling (nothing when quiet or tqdm is missing)."""

    def __init__(self, model, total, quiet=False, adaptive=False):

        self.node, self.npeel, self.bar = model.load_node(), model.npeel, None
        self.adaptive, self.t_end = adaptive, model.t_end
        if adaptive:
            total = 1000                 # per mille of the load path
        if quiet:
            return
        try:
            from tqdm import tqdm
        except ImportError:
            print("skfem-peel: install tqdm for a progress bar", file=sys.stderr)
            return
        self.bar = tqdm(total=total, unit="‰ of t" if adaptive else "inc",
                        desc="solving (load path, per mille)" if adaptive else
                        "solving (increments)", file=sys.stderr,
                        dynamic_ncols=True, leave=True)

    def __call__(self, increment, state, evaluation, stats):
        if self.bar is None:
            return
        import numpy as np

        R = float(np.linalg.norm(evaluation.R[:, self.node]))
        k = int(np.count_nonzero(evaluation.active))
        self.bar.set_postfix_str(f"load-point reaction {R:.4g}, fronts peeling "
                                 f"{k}/{self.npeel}, Newton iterations {stats.iterations}",
                                 refresh=False)
        if self.adaptive:                # adaptive increments: progress in t
            self.bar.update(round(1000 * state.tau / self.t_end) - self.bar.n)
        else:
            self.bar.update(increment - self.bar.n)

    def close(self):
        if self.bar is not None:
            self.bar.close()


# -- run -----------------------------------------------------------------------
def _load(path):
    """Scene and settings of a scene file; a bad file is a CLIError (exit 2)."""
    from .scenefile import SceneFileError, load_scene

    try:
        return load_scene(path)
    except SceneFileError as exc:
        raise CLIError(str(exc)) from None


class Terminated(BaseException):
    """SIGTERM during a run (handled like Ctrl-C)."""


def cmd_run(args):
    import signal

    from .errors import SceneError

    scene, settings = _load(args.scene)
    solver, output = dict(settings["solver"]), dict(settings["output"])
    if args.increments is not None:
        solver["increments"] = args.increments
    if args.every is not None:
        output["every"] = args.every
    if args.render is not None:
        output["render"] = args.render
    if args.xdmf:
        if solver.get("store") == "history":
            raise CLIError("--xdmf needs the member fields: the scene has "
                           "solver.store = \"history\"")
        output["xdmf"] = True
    if args.output is not None and not args.output.strip():
        raise CLIError("-o/--output: empty directory name")
    out = Path(args.output) if args.output else Path("out") / Path(args.scene).stem
    if out.exists() and not out.is_dir():
        raise CLIError(f"{out}: exists and is not a directory")
    model = scene.compile()          # validated by load_scene: cannot fail here
    _fits(model, solver)             # before anything is written
    src = Path(args.scene)
    text = src.read_text(encoding="utf-8")   # before an earlier run moves aside

    from . import __version__, solve
    from .provenance import provenance
    from .stream import DirectoryInUse, RunDirectory, series_width

    base = dict(title=settings["title"], scene=str(src), output=str(out),
                skfem_peel_version=__version__, solver=solver, units=settings["units"],
                provenance=provenance(solver))
    writer = RunDirectory(out, output["prefix"], output["every"], output["vtk"],
                          width=series_width(solver.get("increments")), status=base)
    try:
        writer.start(text, src.suffix if src.suffix in (".toml", ".json") else ".toml")
    except DirectoryInUse as exc:
        raise CLIError(str(exc)) from None
    except OSError as exc:
        raise CLIError(f"{out}: cannot write the output directory: {exc}") from None
    progress = Progress(model, solver["increments"], args.quiet,
                        adaptive=solver.get("rtol") is not None)

    def terminate(signum, frame):
        raise Terminated()

    def hold():
        """Ctrl-C and SIGTERM are ignored while the last files are written
        (a second press would cut them short)."""
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
    old_int = signal.getsignal(signal.SIGINT) or signal.default_int_handler
    old_term = signal.signal(signal.SIGTERM, terminate)
    interrupted = False
    try:
        try:
            result = solve(model, callback=progress, on_row=writer, **solver)
        except (KeyboardInterrupt, Terminated) as exc:
            hold()
            interrupted = True
            progress.close()
            how = "interrupted by the user" if isinstance(exc, KeyboardInterrupt) else \
                "terminated (SIGTERM)"
            writer.abort("interrupted", how)
            print(f"skfem-peel: {how}; increments 0..{max(writer.rows_written - 1, 0)} are "
                  f"in {out}", file=sys.stderr)
            return EXIT_INTERRUPTED
        except SceneError as exc:
            hold()
            writer.abort("error", str(exc))
            raise CLIError(str(exc)) from None
        except Exception as exc:
            hold()
            writer.abort("error", f"internal error: {type(exc).__name__}: {exc}")
            raise
        hold()
        progress.close()
        status = writer.finish(result)
    finally:
        progress.close()
        if not (interrupted and getattr(args, "process", False)):
            # (a process that ends interrupted keeps ignoring later presses: one
            # between here and its end would kill it by the signal, exit -2)
            signal.signal(signal.SIGINT, old_int)
            signal.signal(signal.SIGTERM, old_term)

    code = EXIT_OK if result.ok else EXIT_STOPPED
    problems = []
    if output["xdmf"]:
        import numpy as np

        from .vtk import write_xdmf
        n = result.n_increments
        rows = np.union1d(np.arange(0, n + 1, output["every"]), [n])
        status["files"]["xdmf"] = write_xdmf(result, out / f"{output['prefix']}.xdmf",
                                             rows).name
    if output["plot"]:
        try:
            from .plot import plot_history
            status["files"]["plots"] = [p.name for p in plot_history(out / "history.csv")]
        except ImportError as exc:
            problems.append(f"no plots: {exc} (install skfem-peel[plot])")
    if output["render"] and output["vtk"]:
        try:
            from .render import render_series
            if output["every"] > 1 and result.store == "full":
                # (the series holds every every-th increment: render from the result)
                pngs = _render_result(result, output["render"], out / "render",
                                      output["render_scalar"], stem=output["prefix"])
            else:
                pngs = render_series(out / status["files"]["series"], output["render"],
                                     out / "render", output["render_scalar"])
            status["files"]["render"] = [str(p.relative_to(out)) for p in pngs]
        except (ImportError, ValueError, RuntimeError) as exc:
            problems.append(f"no render: {exc}")
    from .history import write_status
    write_status(out / "status.json", **dict(base, **status))
    for p in problems:
        print(f"skfem-peel: {p}", file=sys.stderr)
        code = max(code, EXIT_STOPPED)
    if not result.ok:
        print(f"skfem-peel: run stopped ({result.status}): {result.message}; "
              f"increments 0..{result.n_increments} are in {out}", file=sys.stderr)
    else:
        _say(args, f"completed {result.n_increments} increments in "
                   f"{status['elapsed_seconds']:.2f} s; results in {out}")
    return code


# -- plot, render, check ----------------------------------------------------------
def _run_dir(path):
    d = Path(path)
    if not d.is_dir():
        raise CLIError(f"{d}: no such run directory")
    return d


def _from_result(path):
    """A ``result.npz`` (or a run directory holding only one) as a Result."""
    from .errors import SceneError
    from .resultfile import load_result

    try:
        return load_result(path)
    except SceneError as exc:
        raise CLIError(str(exc)) from None


def cmd_plot(args):
    import tempfile

    d = Path(args.dir)
    npz = d if d.suffix == ".npz" else d / "result.npz"
    if d.suffix != ".npz":
        d = _run_dir(d)
        if not (d / "history.csv").is_file() and not npz.is_file():
            raise CLIError(f"{d}: no history.csv (run 'skfem-peel run' first)")
    try:
        from .plot import plot_history
    except ImportError as exc:
        raise CLIError(f"plotting needs matplotlib: {exc}", EXIT_STOPPED) from None
    try:
        if d.suffix == ".npz" or not (d / "history.csv").is_file():
            from .history import write_history
            result = _from_result(npz)
            with tempfile.TemporaryDirectory() as tmp:
                csv = write_history(result, Path(tmp) / "history.csv")
                paths = plot_history(csv, out_dir=npz.parent,
                                     units=getattr(result.model.scene, "units", {}))
        else:
            paths = plot_history(d)
    except ValueError as exc:
        raise CLIError(str(exc)) from None
    _say(args, "wrote " + ", ".join(str(p) for p in paths))
    return EXIT_OK


def _render_result(result, increments, out_dir, scalar, stem="peel", **kw):
    """Render ``increments`` of ``result`` (negative ones counted from the
    end; :func:`skfem_peel.vtk.write_vtk` checks the range) through a
    temporary ``.vtu`` series: PNGs ``<out_dir>/<stem>_NNNN.png``."""
    import tempfile

    from .render import render_series
    from .vtk import write_vtk
    n = result.n_increments
    with tempfile.TemporaryDirectory() as tmp:
        pvd = write_vtk(result, Path(tmp) / stem, increments)
        return render_series(pvd, [k if k >= 0 else n + 1 + k for k in increments], out_dir,
                             scalar, **kw)


def cmd_render(args):
    d = Path(args.dir)
    if not d.exists():
        raise CLIError(f"{d}: no such run directory")
    try:
        from .render import find_series, render_series
        if d.suffix == ".npz":                 # render from the result file
            result = _from_result(d)
            if result.store != "full":
                raise CLIError(f"{d}: stored with store='history': no member fields "
                               "to render")
            paths = _render_result(result, args.increments or [-1],
                                   args.output or d.parent / "render", args.scalar,
                                   size=tuple(args.size), gif=args.gif, fps=args.fps)
        else:
            pvd = find_series(d)
            paths = render_series(pvd, args.increments, args.output, args.scalar,
                                  tuple(args.size), gif=args.gif, fps=args.fps)
    except ImportError as exc:
        raise CLIError(f"rendering needs pyvista: {exc}", EXIT_STOPPED) from None
    except (FileNotFoundError, ValueError) as exc:
        raise CLIError(str(exc)) from None
    _say(args, "wrote " + ", ".join(str(p) for p in paths))
    return EXIT_OK


def _fits(model, solver):
    """The run's memory estimate; a CLIError (exit 2) when it cannot fit."""
    from .errors import SceneError
    from .solver import require_memory

    try:
        return require_memory(model, solver.get("increments", 100),
                              solver.get("store", "full"))
    except SceneError as exc:
        raise CLIError(str(exc)) from None


def cmd_check(args):

    scene, settings = _load(args.scene)
    m = scene.compile()
    est = _fits(m, settings["solver"])
    print(f"{args.scene}: ok: {len(scene.nodes)} nodes, {len(scene.strips)} strips "
          f"({m.npeel} peeling), {m.nelems} elements, {m.presc_dofs.size} prescribed "
          f"components, load point {m.describe_node(m.load_node())}, "
          f"{settings['solver']['increments']} increments; memory about "
          f"{est.describe()}")
    return EXIT_OK


# -- parser --------------------------------------------------------------------
def _increments(text):
    try:
        out = [int(v) for v in text.replace(",", " ").split()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected increment numbers, "
                                         "e.g. '0,10,-1'") from None
    if not out:
        raise argparse.ArgumentTypeError("expected at least one increment number")
    return out


class _Version(argparse.Action):
    """``--version``: one line, not wrapped by argparse."""

    def __call__(self, parser, namespace, values, option_string=None):
        from .provenance import version_line
        print(version_line())
        parser.exit()


class _Parser(argparse.ArgumentParser):
    """Argument errors as one line, ``skfem-peel: error: ...`` (exit 2), as
    every other input error, not argparse's usage text."""

    def error(self, message):
        print(f"skfem-peel: error: {one_line(message)} (see '{self.prog} -h')",
              file=sys.stderr)
        self.exit(EXIT_INPUT)


def build_parser():
    p = _Parser(
        prog="skfem-peel",
        description="Simultaneous peeling of thin elastic strip networks "
                    "(Özdemir 2017): run scene files, plot and render results.")
    p.add_argument("--version", action=_Version, nargs=0,
                   help="versions of skfem-peel and its dependencies, and exit")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    r = sub.add_parser("run", help="solve a scene file and write results",
                       description="Solve SCENE (TOML or JSON) and write the "
                       "ParaView series, history.csv, status.json and plots to DIR.")
    r.add_argument("scene", metavar="SCENE")
    r.add_argument("-o", "--output", metavar="DIR",
                   help="output directory (default: out/<scene name>)")
    r.add_argument("-q", "--quiet", action="store_true", help="no progress bar or summary")
    r.add_argument("-n", "--increments", type=int, metavar="N",
                   help="override solver.increments")
    r.add_argument("--every", type=int, metavar="K",
                   help="write every K-th increment to the series (and the last)")
    r.add_argument("--render", type=_increments, metavar="INCS",
                   help="render these increments after the run, e.g. '0,50,-1'")
    r.add_argument("--xdmf", action="store_true",
                   help="also write an XDMF time series (<prefix>.xdmf, meshio)")
    r.set_defaults(func=cmd_run)

    pl = sub.add_parser("plot", help="redraw the plots of a run from history.csv "
                        "(or from a result.npz)")
    pl.add_argument("dir", metavar="DIR", help="run directory or result.npz")
    pl.add_argument("-q", "--quiet", action="store_true")
    pl.set_defaults(func=cmd_plot)

    rd = sub.add_parser("render", help="PNG snapshots of a run with pyvista (off-screen)")
    rd.add_argument("dir", metavar="DIR", help="run directory, a .pvd or a result.npz")
    rd.add_argument("-i", "--increments", type=_increments, metavar="INCS",
                    help="increments to draw, e.g. '0,10,-1' (default: the last)")
    rd.add_argument("--scalar", default="axial_force",
                    help="cell array that colours the tubes (default axial_force)")
    rd.add_argument("--size", type=int, nargs=2, default=(1280, 960), metavar=("W", "H"))
    rd.add_argument("-o", "--output", metavar="OUTDIR",
                    help="where to write the PNGs (default DIR/render)")
    rd.add_argument("--gif", metavar="FILE",
                    help="also write the frames as an animated GIF (imageio)")
    rd.add_argument("--fps", type=float, default=5.0,
                    help="frames per second of the GIF (default 5)")
    rd.add_argument("-q", "--quiet", action="store_true")
    rd.set_defaults(func=cmd_render)

    c = sub.add_parser("check", help="validate a scene file without solving")
    c.add_argument("scene", metavar="SCENE")
    c.set_defaults(func=cmd_check)
    return p


def _ignore_interrupts() -> None:
    """Ctrl-C and SIGTERM ignored from now on (a process that is ending)."""
    import signal
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)


def main(argv=None, *, process: bool = False):
    """The ``skfem-peel`` command line (``argv``: its arguments, else
    ``sys.argv``); returns the exit status.  ``process``: the command is the
    whole process (:func:`console`), which ends with it: an interrupted one
    then keeps ignoring Ctrl-C and SIGTERM to its end; called from Python,
    the handlers it replaced are put back."""
    args = build_parser().parse_args(argv)
    if getattr(args, "increments", None) is not None and args.command == "run" \
            and args.increments < 1:
        print("skfem-peel: error: --increments must be a positive integer",
              file=sys.stderr)
        return EXIT_INPUT
    if getattr(args, "every", None) is not None and args.every < 1:
        print("skfem-peel: error: --every must be a positive integer", file=sys.stderr)
        return EXIT_INPUT
    args.process = process
    try:
        code = args.func(args)
        if code == EXIT_INTERRUPTED and args.process:
            _ignore_interrupts()         # (the process ends now: later presses are moot)
        return code
    except CLIError as exc:
        print(f"skfem-peel: error: {one_line(exc)}", file=sys.stderr)
        return exc.code
    except KeyboardInterrupt:        # outside a solve (run handles its own): no traceback
        if args.process:
            _ignore_interrupts()
        print("skfem-peel: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except Exception as exc:
        if os.environ.get("SKFEM_PEEL_DEBUG"):
            raise
        msg = one_line(" ".join(str(exc).split()))[:200]
        print(f"skfem-peel: internal error: {type(exc).__name__}: {msg} (a bug: please "
              "report it with the scene file; SKFEM_PEEL_DEBUG=1 shows the traceback)",
              file=sys.stderr)
        return EXIT_STOPPED


def console() -> int:
    """Entry point of the ``skfem-peel`` executable (and ``python -m
    skfem_peel.cli``): :func:`main` as the whole process."""
    return main(process=True)


if __name__ == "__main__":
    sys.exit(console())
