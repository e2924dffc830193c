"""Small helpers shared by the examples beyond the paper (argument parsing,
figure saving); the paper's examples use ``_paper.py``."""
import argparse
import os


def output_dir(name, doc, argv=None):
    """Parse ``-o OUTDIR`` (default ``out/<name>``), create it, return it."""
    ap = argparse.ArgumentParser(description=doc.strip().splitlines()[0])
    ap.add_argument("-o", "--out", default=os.path.join("out", name))
    out = ap.parse_args(argv).out
    os.makedirs(out, exist_ok=True)
    return out


def figure(*args, **kw):
    """A matplotlib figure on the Agg backend (no display needed)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt.subplots(*args, **kw)


def save(fig, path):
    """Lay out, write and close ``fig``."""
    import matplotlib.pyplot as plt

    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path
