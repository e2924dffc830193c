"""Which optional linear-solver backends are installed (without importing skfem_peel)."""


def have_qdldl():
    try:
        import qdldl  # noqa: F401
    except ImportError:
        return False
    return True
