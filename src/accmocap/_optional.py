"""Optional dependencies: import one, or fail with one line that says how to install it.

The core (``pip install .``) needs numpy, scipy, click, matplotlib and tqdm only; the live view and
serial/UDP sources need the ``live`` extra, Dask batches the ``batch`` extra, Parquet the ``parquet``
extra (``pyproject.toml``).
"""

from __future__ import annotations

import importlib

from .errors import MissingDependencyError

__all__ = ["require"]


def require(module: str, package: str, extra: str, what: str):
    """``importlib.import_module(module)``, or :class:`MissingDependencyError` naming ``what`` needs it
    and the install line (``pip install "accmocap[extra]"`` or ``pip install package``)."""
    try:
        return importlib.import_module(module)
    except ImportError:
        raise MissingDependencyError(
            f"{what} needs the optional package '{package}', which is not installed; "
            f"install it with: pip install \"accmocap[{extra}]\" (or pip install {package})") from None
