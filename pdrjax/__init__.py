"""pdrjax: magnetometer-aided pedestrian dead reckoning in JAX.

Subpackages follow the flow of data: ``geometry`` (rotation math and the frame conventions of the whole
package), ``types`` (`Recording`, `Truth`), ``magnetics`` (error model, ellipsoid calibration, online
residual-bias UKF), ``filters`` (the generic UKF), ``sim`` (synthetic walks), ``io`` (loaders of real
recordings), ``pdr`` (the pipeline and its stage Modules), ``params`` (parameter trees by dotted path),
``evaluate`` (scores against references) and ``study`` (tasks, Monte Carlo, fitting, figures).

The main entry points are importable from here: `run`, `run_schemes`, `run_smooth`, `PdrParams`,
`simulate`, `Scenario`, `fit_ellipsoid`, `track_residual_bias`, `monte_carlo`, `compose`, `run_task`.
"""

from pdrjax._platform import avoid_lapack_pool_deadlock, avoid_ynn_miscompile

# Before any computation starts the JAX backend (see the functions' docstrings).
avoid_lapack_pool_deadlock()
avoid_ynn_miscompile()

from pdrjax import geometry as geometry  # noqa: E402
from pdrjax import magnetics as magnetics  # noqa: E402
from pdrjax import params as params  # noqa: E402
from pdrjax import pdr as pdr  # noqa: E402
from pdrjax import sim as sim  # noqa: E402
from pdrjax.magnetics import fit_ellipsoid as fit_ellipsoid  # noqa: E402
from pdrjax.magnetics import track_residual_bias as track_residual_bias  # noqa: E402
from pdrjax.pdr import PdrParams as PdrParams  # noqa: E402
from pdrjax.pdr import run as run  # noqa: E402
from pdrjax.pdr import run_schemes as run_schemes  # noqa: E402
from pdrjax.pdr import run_smooth as run_smooth  # noqa: E402
from pdrjax.sim import Scenario as Scenario  # noqa: E402
from pdrjax.sim import simulate as simulate  # noqa: E402

__all__ = [
    "PdrParams",
    "Scenario",
    "compose",
    "fit_ellipsoid",
    "geometry",
    "magnetics",
    "monte_carlo",
    "params",
    "pdr",
    "run",
    "run_schemes",
    "run_smooth",
    "run_task",
    "sim",
    "simulate",
    "track_residual_bias",
]
__version__ = "0.1.0"

# The study layer (pandas, Hydra on demand) and evaluate load on first use, so `import pdrjax.io` stays light
# and the core never imports them.
_LAZY = {"monte_carlo": "pdrjax.study", "compose": "pdrjax.study", "run_task": "pdrjax.study"}


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    if name in ("study", "evaluate", "io", "filters", "types"):
        import importlib

        return importlib.import_module(f"pdrjax.{name}")
    raise AttributeError(f"module 'pdrjax' has no attribute {name!r}")
