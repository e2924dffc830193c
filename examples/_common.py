"""Argument parsing shared by the examples beyond the paper; the paper's
examples use ``_paper.py``, figures come from ``skfem_peel.plot``."""
import argparse
import os


def output_dir(name, doc, argv=None):
    """Parse ``-o OUTDIR`` (default ``out/<name>``), create it, return it."""
    ap = argparse.ArgumentParser(description=doc.strip().splitlines()[0])
    ap.add_argument("-o", "--out", default=os.path.join("out", name))
    out = ap.parse_args(argv).out
    os.makedirs(out, exist_ok=True)
    return out
