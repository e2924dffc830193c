import os
import sys

sys.path.insert(0, os.path.dirname(__file__))
os.environ.setdefault("MPLBACKEND", "Agg")


def pytest_terminal_summary(terminalreporter):
    """How many fuzzing cases ran, by kind (tests/test_fuzz.py)."""
    fuzzing = sys.modules.get("fuzzing")
    if fuzzing is not None and fuzzing.COUNT:
        total = sum(fuzzing.COUNT.values())
        kinds = ", ".join(f"{k} {v}" for k, v in sorted(fuzzing.COUNT.items()))
        ended = ", ".join(f"{k} {v}" for k, v in sorted(fuzzing.STATUS.items()))
        terminalreporter.write_line(f"fuzzing: {total} cases ({kinds}); solves ended: "
                                    f"{ended}; SKFEM_PEEL_FUZZ={fuzzing.SCALE}")
