"""Generic additive-noise unscented Kalman filter: sigma points, predict, update, scan driver."""

from pdrjax.filters.linalg import safe_cholesky as safe_cholesky
from pdrjax.filters.linalg import symmetrize as symmetrize
from pdrjax.filters.sigma_points import DEFAULT_SCHEME as DEFAULT_SCHEME
from pdrjax.filters.sigma_points import CubatureSigmaPoints as CubatureSigmaPoints
from pdrjax.filters.sigma_points import JulierSigmaPoints as JulierSigmaPoints
from pdrjax.filters.sigma_points import MerweSigmaPoints as MerweSigmaPoints
from pdrjax.filters.sigma_points import SigmaPointScheme as SigmaPointScheme
from pdrjax.filters.sigma_points import sigma_points as sigma_points
from pdrjax.filters.ukf import AdditiveNoiseModel as AdditiveNoiseModel
from pdrjax.filters.ukf import FilterResult as FilterResult
from pdrjax.filters.ukf import Prediction as Prediction
from pdrjax.filters.ukf import Update as Update
from pdrjax.filters.ukf import ukf_filter as ukf_filter
from pdrjax.filters.ukf import ukf_predict as ukf_predict
from pdrjax.filters.ukf import ukf_update as ukf_update

__all__ = [
    "DEFAULT_SCHEME",
    "AdditiveNoiseModel",
    "CubatureSigmaPoints",
    "FilterResult",
    "JulierSigmaPoints",
    "MerweSigmaPoints",
    "Prediction",
    "SigmaPointScheme",
    "Update",
    "safe_cholesky",
    "sigma_points",
    "symmetrize",
    "ukf_filter",
    "ukf_predict",
    "ukf_update",
]
