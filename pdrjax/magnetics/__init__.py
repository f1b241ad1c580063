"""Magnetometer error model (paper Eq. 1–10) and initial calibration by ellipsoid fitting."""

from pdrjax.magnetics.ellipsoid import NUM_PARAMETERS as NUM_PARAMETERS
from pdrjax.magnetics.ellipsoid import EllipsoidFit as EllipsoidFit
from pdrjax.magnetics.ellipsoid import FitResult as FitResult
from pdrjax.magnetics.ellipsoid import fit_ellipsoid as fit_ellipsoid
from pdrjax.magnetics.error_model import ErrorRanges as ErrorRanges
from pdrjax.magnetics.error_model import MagneticErrors as MagneticErrors
from pdrjax.magnetics.error_model import distort as distort
from pdrjax.magnetics.error_model import non_orthogonality_matrix as non_orthogonality_matrix
from pdrjax.magnetics.error_model import sample_errors as sample_errors
from pdrjax.magnetics.error_model import undistort as undistort

__all__ = [
    "NUM_PARAMETERS",
    "EllipsoidFit",
    "ErrorRanges",
    "FitResult",
    "MagneticErrors",
    "distort",
    "fit_ellipsoid",
    "non_orthogonality_matrix",
    "sample_errors",
    "undistort",
]
