"""Magnetometer error model (Eq. 1–10), initial calibration by ellipsoid fitting (or a hard-iron-only sphere),
online residual-bias UKF (Eq. 11–24)."""

from pdrjax.magnetics.ellipsoid import NUM_PARAMETERS as NUM_PARAMETERS
from pdrjax.magnetics.ellipsoid import EllipsoidFit as EllipsoidFit
from pdrjax.magnetics.ellipsoid import FitResult as FitResult
from pdrjax.magnetics.ellipsoid import SpherePrior as SpherePrior
from pdrjax.magnetics.ellipsoid import fit_ellipsoid as fit_ellipsoid
from pdrjax.magnetics.error_model import ErrorRanges as ErrorRanges
from pdrjax.magnetics.error_model import MagneticErrors as MagneticErrors
from pdrjax.magnetics.error_model import distort as distort
from pdrjax.magnetics.error_model import non_orthogonality_matrix as non_orthogonality_matrix
from pdrjax.magnetics.error_model import sample_errors as sample_errors
from pdrjax.magnetics.error_model import undistort as undistort
from pdrjax.magnetics.online import BiasTrack as BiasTrack
from pdrjax.magnetics.online import ResidualBiasFilter as ResidualBiasFilter
from pdrjax.magnetics.online import residual_bias_model as residual_bias_model
from pdrjax.magnetics.online import track_residual_bias as track_residual_bias
from pdrjax.magnetics.sphere import SphereFit as SphereFit
from pdrjax.magnetics.sphere import fit_sphere as fit_sphere

__all__ = [
    "NUM_PARAMETERS",
    "BiasTrack",
    "EllipsoidFit",
    "ErrorRanges",
    "FitResult",
    "MagneticErrors",
    "ResidualBiasFilter",
    "SphereFit",
    "SpherePrior",
    "distort",
    "fit_ellipsoid",
    "fit_sphere",
    "non_orthogonality_matrix",
    "residual_bias_model",
    "sample_errors",
    "track_residual_bias",
    "undistort",
]
