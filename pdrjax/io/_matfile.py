"""Reading MATLAB ``.mat`` files for the loaders (scipy is an optional dependency: ``pip install pdrjax[io]``)."""

from __future__ import annotations

import zlib
from pathlib import Path

__all__ = ["load_mat"]


def load_mat(path: Path, source: str) -> dict:
    """The variables of a MAT v4/v5/v7 file as nested dicts and arrays (``scipy.io.loadmat``, cells
    simplified), without MATLAB's ``__header__``-style metadata entries.

    Raises:
        ImportError: scipy is not installed.
        ValueError: the file is empty or not a MAT file scipy can read (an HDF5-based v7.3 file included).
    """
    try:
        import scipy.io
    except ImportError:
        raise ImportError(
            f"{source}: reading MATLAB .mat files needs scipy, an optional dependency of pdrjax: "
            "pip install pdrjax[io]"
        ) from None
    from scipy.io.matlab import MatReadError

    if path.stat().st_size == 0:
        raise ValueError(f"{source}: {path.name} is empty (0 bytes); expected a MATLAB .mat file")
    # What scipy raises on a cut or corrupt file (measured by truncating and flipping bytes of the vendored
    # files): MatReadError, OSError, zlib.error, ValueError, and TypeError / IndexError from the parser
    # reading garbage as element headers. Only loadmat runs inside the try, so none of pdrjax's is hidden.
    errors = (MatReadError, OSError, EOFError, zlib.error, ValueError, TypeError, IndexError, OverflowError)
    try:
        variables = scipy.io.loadmat(path, simplify_cells=True)
    except NotImplementedError:
        raise ValueError(
            f"{source}: {path.name} is a MATLAB v7.3 (HDF5) file; re-save it in MATLAB with save(..., '-v7')"
        ) from None
    except errors as exc:
        raise ValueError(
            f"{source}: {path.name} could not be read as a MATLAB .mat file ({exc}); is it truncated, or not "
            "a .mat file?"
        ) from None
    return {name: value for name, value in variables.items() if not name.startswith("__")}
