"""Run the three paper examples and refresh the figures of
``docs/paper-reproduction.md`` (small PNGs in ``docs/figures/``).

    python examples/paper_report.py [-o OUTDIR] [--studies] [--dpi 72]

``OUTDIR`` (default ``out/paper_report``) receives every example's full
output (series, PNGs, ``numbers.json``); only the PNGs are copied to
``docs/figures``.  ``--studies`` adds the theta0, convergence, backbone-area,
seed and spread studies quoted in the document (a few minutes).
"""
import argparse
import shutil
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import _paper  # noqa: E402
import double_peel  # noqa: E402
import random_orientation  # noqa: E402
import staple_pin  # noqa: E402

FIGURES = {"double_peel": ["case_I.png", "case_II.png", "case_III.png"],
           "staple_pin": ["fig10.png", "fig11.png", "fig11_c100_3d.png", "fig11_c1_3d.png"],
           "random_orientation": ["fig12.png", "fig12_layout.png"]}


def small(src, dst, colors=96):
    """Copy a PNG with a reduced palette (a few tens of kB for the docs)."""
    try:
        from PIL import Image
    except ImportError:                         # pragma: no cover - pillow comes with mpl
        return shutil.copyfile(src, dst)
    with Image.open(src) as im:
        im.convert("RGB").quantize(colors=colors).save(dst, optimize=True)
    return dst


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.strip().split("\n\n")[0])
    p.add_argument("-o", "--out", default="out/paper_report")
    p.add_argument("--dpi", type=int, default=72)
    p.add_argument("--studies", action="store_true")
    p.add_argument("--docs", default=str(_paper.ROOT / "docs" / "figures"),
                   help="where the PNGs go (default: docs/figures of this checkout)")
    args = p.parse_args(argv)
    out, docs = Path(args.out), Path(args.docs)
    extra = ["--studies"] if args.studies else []
    common = ["--dpi", str(args.dpi)]
    double_peel.main(["-o", str(out / "double_peel")] + common)
    staple_pin.main(["-o", str(out / "staple_pin")] + common + extra)
    random_orientation.main(["-o", str(out / "random_orientation")] + common + extra)
    docs.mkdir(parents=True, exist_ok=True)
    for name, files in FIGURES.items():
        for f in files:
            dst = docs / (f if name != "double_peel" else f"double_peel_{f}")
            small(out / name / f, dst)
            print(f"{dst} ({dst.stat().st_size // 1024} kB)")


if __name__ == "__main__":
    main()
