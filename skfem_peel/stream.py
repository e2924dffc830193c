"""A run directory written while the run goes: nothing computed is lost.

:class:`RunDirectory` is what ``skfem-peel run`` writes with.  Before the
solve it moves the files of an earlier run in the directory into
``previous/`` (so two runs never mix and nothing is deleted before it is
replaced) and writes ``status.json`` ("running", with the process id and the
provenance).  A directory that a live run is writing (its ``status.json``
says "running" with the id of a process that exists on this machine) is
refused (:class:`DirectoryInUse`).  An earlier run that did not finish
(killed: still "running"; interrupted) does not push out a finished run kept
in ``previous/``: it goes to ``previous-unfinished/`` instead.  After every
stored increment (``solve(..., on_row=...)``) it appends the row to ``history.csv`` (flushed) and writes that increment's
``.vtu`` (every ``every``-th, through a temporary file renamed into place);
the ``.pvd`` and ``status.json`` are rewritten atomically at most every
``interval`` seconds.  At the end — completed, stopped, interrupted (Ctrl-C,
SIGTERM) or failed — it writes the last ``.vtu``, the ``.pvd``, the result
file ``result.npz`` and the final ``status.json``; ``previous/`` is removed
once the new run has finished (it stays after an interruption or an error).

After a hard kill (SIGKILL, power loss) the directory is still readable:
every ``.vtu`` is complete, ``history.csv`` holds every row (a row cut
mid-line is skipped by the readers), the ``.pvd`` lists the files up to its
last rewrite, and ``status.json`` still says "running" with the ``pid`` and
the time of its last ``update``.
"""
import os
import re
import shutil
import time
from pathlib import Path
from typing import Optional, TextIO

from .history import csv_lines, history_table, read_status, result_status, write_status

#: Names of the files a run writes (besides ``<prefix>_NNNN.vtu``/``.pvd``).
RUN_FILES = ("history.csv", "status.json", "result.npz", "force-displacement.png",
             "peel-lengths.png")


class DirectoryInUse(RuntimeError):
    """The run directory belongs to a run that is still going."""


#: Statuses of a run that did not finish (a killed run still says "running").
UNFINISHED = ("running", "interrupted")


def _status_of(folder: Path) -> Optional[dict]:
    """``folder/status.json``, or None where there is none or it is unreadable."""
    try:
        d = read_status(folder / "status.json")
    except (OSError, ValueError):
        return None
    return d if isinstance(d, dict) else None


def live_pid(status: Optional[dict]) -> Optional[int]:
    """The process id of the run ``status`` describes if it says "running"
    and that process exists (on this machine), else None."""
    if not status or status.get("status") != "running":
        return None
    pid = status.get("pid")
    if not isinstance(pid, int) or isinstance(pid, bool) or pid <= 0 or pid == os.getpid():
        return None
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return None
    except OSError:
        return pid                     # (exists: another user's)
    return pid


def earlier_run(out: Path) -> list:
    """Files and folders of an earlier run in ``out``: the names of
    :data:`RUN_FILES`, any ``.pvd`` / ``.vtu`` series, ``scene.toml`` /
    ``scene.json`` and ``render/``."""
    if not out.is_dir():
        return []
    found = []
    for p in out.iterdir():
        if p.name in ("previous", "previous-unfinished"):
            continue
        if p.is_file() and (p.name in RUN_FILES or p.suffix in (".pvd", ".vtu", ".xdmf")
                            or p.name in ("scene.toml", "scene.json")
                            or re.fullmatch(r"\..*\.tmp(\.vtu)?", p.name)):
            found.append(p)
        elif p.is_dir() and p.name == "render":
            found.append(p)
    return found


class RunDirectory:
    """Streams a run into ``out`` (see the module docstring)."""

    def __init__(self, out, prefix: str = "peel", every: int = 1, vtk: bool = True,
                 width: int = 4, interval: float = 0.5, status: Optional[dict] = None):
        self.out = Path(out)
        self.prefix, self.every, self.vtk = prefix, int(every), bool(vtk)
        self.width, self.interval = int(width), float(interval)
        self.base = dict(status or {})
        self.result = None
        self.files: list[Path] = []
        self.times: list[float] = []
        self.rows_written = 0
        self.previous: Optional[Path] = None
        self._last_flush = 0.0
        self._csv: Optional[TextIO] = None
        self._last_vtu_row = -1
        self.t0 = time.perf_counter()

    # -- before the solve ---------------------------------------------------------
    def start(self, scene_text: Optional[str] = None, scene_suffix: str = ".toml"):
        """Make the directory, move an earlier run into ``previous/``, write
        the scene copy and ``status.json`` ("running")."""
        mine = _status_of(self.out)
        pid = live_pid(mine)
        if pid is not None:
            raise DirectoryInUse(f"{self.out}: a run (process {pid}) is writing it; wait "
                                 "for it to end or choose another output directory")
        self.out.mkdir(parents=True, exist_ok=True)
        old = earlier_run(self.out)
        if old:
            prev = self.out / "previous"
            kept = _status_of(prev) if prev.is_dir() else None
            if ((mine is None or mine.get("status") in UNFINISHED)
                    and kept is not None and kept.get("status") not in UNFINISHED):
                prev = self.out / "previous-unfinished"    # (a finished run stays)
            if prev.exists():
                shutil.rmtree(prev)          # two runs back: the last one replaced it
            prev.mkdir()
            for p in old:
                os.replace(p, prev / p.name)
            self.previous = prev
        if scene_text is not None:
            (self.out / f"scene{scene_suffix}").write_text(scene_text)
        self._csv = open(self.out / "history.csv", "w", newline="")
        self._status("running", message="solving", completed_increments=0)

    # -- after every stored increment ------------------------------------------------
    def __call__(self, result, row: int) -> None:
        """``solve(..., on_row=...)``: book increment ``row`` of ``result``."""
        self.result = result
        sub = result.tail(max(row - 1, 0))            # the row and the one before it
        names, table = history_table(sub)
        assert self._csv is not None, "start() first"
        self._csv.write(csv_lines(names, table[-1:], header=row == 0))
        self._csv.flush()
        self.rows_written = row + 1
        if self.vtk and row % self.every == 0:
            self._write_vtu(sub, row)
        now = time.perf_counter()
        if now - self._last_flush >= self.interval:
            self._flush(row)

    def _write_vtu(self, sub, row):
        from .vtk import _write_vtu, row_mesh, series_arrays

        arr = series_arrays(sub, [sub.n_increments])
        name = f"{self.prefix}_{row:0{self.width}d}.vtu"
        _write_vtu(self.out / name, *row_mesh(arr, 0))
        self.files.append(name)
        self.times.append(float(sub._t[-1]))
        self._last_vtu_row = row

    def _flush(self, row):
        from .vtk import write_pvd

        if self.files:
            write_pvd(self.out / f"{self.prefix}.pvd", self.files, self.times)
        self._status("running", message=f"solving: increment {row} done",
                     completed_increments=row)
        self._last_flush = time.perf_counter()

    def _status(self, status, **fields):
        write_status(self.out / "status.json", **dict(
            self.base, status=status, pid=os.getpid(),
            updated=time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            elapsed_seconds=time.perf_counter() - self.t0, files=self._files(),
            **({"previous_run": f"{self.previous.name}/"} if self.previous else {}),
            **fields))

    # -- at the end -------------------------------------------------------------------
    def _close(self, interrupted: bool = False):
        if self._csv is not None and not self._csv.closed:
            self._csv.close()
        result = self.result
        if result is None or not self.rows_written:
            return None
        if interrupted:
            self._reconcile(result)
        if len(result._t) != self.rows_written:      # interrupted inside a row
            result = result.tail(0, self.rows_written)
        last = self.rows_written - 1
        if self.vtk and self._last_vtu_row != last:
            self._write_vtu(result.tail(max(last - 1, 0)), last)
        if self.files:
            from .vtk import write_pvd
            write_pvd(self.out / f"{self.prefix}.pvd", self.files, self.times)
        result.save(self.out / "result.npz")
        return result

    def _reconcile(self, result) -> None:
        """After an interruption: count a row whose booking was complete
        (the result holds all of it) though the interrupt came between its
        line in ``history.csv`` and the count, and make ``history.csv`` hold
        exactly the counted rows (a line cut by the interrupt, or one too
        many, is written again from the result)."""
        n = self.rows_written
        if len(result._t) > n and result.complete_rows() > n:
            n += 1                                    # booked; its line may be out
        path = self.out / "history.csv"
        if _complete_lines(path) == n + 1:                        # header + n rows
            self.rows_written = n
            return
        names, table = history_table(result.tail(0, n))
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text(csv_lines(names, table, header=True))
        os.replace(tmp, path)
        self.rows_written = n

    def finish(self, result, **extra) -> dict:
        """The solve returned: last files, ``status.json`` from the result;
        ``previous/`` goes (this run replaces it).  Returns the status fields."""
        self.result = result
        self._close()
        fields = dict(result_status(result), **extra)
        fields["files"] = self._files()
        fields["elapsed_seconds"] = time.perf_counter() - self.t0
        for name in ("previous", "previous-unfinished"):       # this run replaces them
            if (self.out / name).is_dir():
                shutil.rmtree(self.out / name)
        self.previous = None
        write_status(self.out / "status.json", **dict(self.base, **fields))
        return fields

    def abort(self, status: str, message: str) -> None:
        """The solve was interrupted or failed: keep what was computed and say
        where and why it stopped."""
        if self.result is not None:          # the result file says so too
            self.result.status, self.result.message = status, message
        kept = None
        try:
            kept = self._close(interrupted=True)
        except Exception as exc:            # the run's own error is the one to report
            message += f" (and writing the last files failed: {exc})"
        done = max(self.rows_written - 1, 0)
        fields = {}
        if kept is not None:                 # what was reached (t, events)
            try:
                fields.update(result_status(kept))
            except Exception:               # (a status line only: never in the way)
                pass
        fields.update(status=status, message=message + (
            f"; increments 0..{done} are in {self.out}" if self.rows_written else ""),
            completed_increments=done, files=self._files())
        if self.previous is not None:
            fields["previous_run"] = f"{self.previous.name}/"
        write_status(self.out / "status.json", **dict(
            self.base, **fields, elapsed_seconds=time.perf_counter() - self.t0))

    def _files(self) -> dict:
        files = {"history": "history.csv"}
        if self.files:
            files["series"] = f"{self.prefix}.pvd"
        if (self.out / "result.npz").exists() and self.result is not None:
            files["result"] = "result.npz"
        return files


def _complete_lines(path: Path, chunk: int = 1 << 20) -> int:
    """Lines of ``path`` if it ends with a line break, else -1 (a line cut
    short); read in chunks (a long run's history need not fit in memory)."""
    lines, last = 0, b""
    try:
        with open(path, "rb") as f:
            while True:
                block = f.read(chunk)
                if not block:
                    break
                lines += block.count(b"\n")
                last = block[-1:]
    except OSError:
        return -1
    return lines if last == b"\n" else -1


def series_width(increments: Optional[int]) -> int:
    """Digits of the ``.vtu`` numbers: at least 4, enough for ``increments``."""
    return max(4, len(str(int(increments)))) if increments else 4


__all__ = ["RunDirectory", "earlier_run", "series_width", "RUN_FILES"]
