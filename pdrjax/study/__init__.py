"""Studies: tasks (Monte Carlo over walks × schemes × parameter points, real-data evaluations,
fitting), their configuration, summaries, figures, collection.

`compose` builds the `Config` the entry point ``experiments/run.py`` would run; `run_task` runs it. Hydra
is imported only by `pdrjax.study.compose`; every task takes a plain `Config`.
"""

from pdrjax.study.collect import collect as collect
from pdrjax.study.compose import compose as compose
from pdrjax.study.config import Config as Config
from pdrjax.study.config import build as build
from pdrjax.study.fitting import DEFAULT_BOUNDS as DEFAULT_BOUNDS
from pdrjax.study.fitting import ParameterFit as ParameterFit
from pdrjax.study.fitting import cross_validate as cross_validate
from pdrjax.study.fitting import fit_pdr_params as fit_pdr_params
from pdrjax.study.fitting import held_out_rms as held_out_rms
from pdrjax.study.fitting import random_search as random_search
from pdrjax.study.montecarlo import KeptWalk as KeptWalk
from pdrjax.study.montecarlo import apply_point as apply_point
from pdrjax.study.montecarlo import grid_points as grid_points
from pdrjax.study.montecarlo import monte_carlo as monte_carlo
from pdrjax.study.montecarlo import parameter_columns as parameter_columns
from pdrjax.study.montecarlo import walk_keys as walk_keys
from pdrjax.study.provenance import provenance as provenance
from pdrjax.study.summary import PAPER_CLOSED_LOOP_PERCENT as PAPER_CLOSED_LOOP_PERCENT
from pdrjax.study.summary import bootstrap_ci as bootstrap_ci
from pdrjax.study.summary import ordering_fraction as ordering_fraction
from pdrjax.study.summary import summarize as summarize
from pdrjax.study.summary import table_markdown as table_markdown
from pdrjax.study.tasks import TASKS as TASKS
from pdrjax.study.tasks import TaskOutput as TaskOutput
from pdrjax.study.tasks import apply_precision as apply_precision
from pdrjax.study.tasks import run_task as run_task

__all__ = [
    "DEFAULT_BOUNDS",
    "PAPER_CLOSED_LOOP_PERCENT",
    "TASKS",
    "Config",
    "KeptWalk",
    "ParameterFit",
    "TaskOutput",
    "apply_point",
    "apply_precision",
    "bootstrap_ci",
    "build",
    "collect",
    "compose",
    "cross_validate",
    "fit_pdr_params",
    "grid_points",
    "held_out_rms",
    "monte_carlo",
    "ordering_fraction",
    "parameter_columns",
    "provenance",
    "random_search",
    "run_task",
    "summarize",
    "table_markdown",
    "walk_keys",
]
