"""The one entry point: compose the Hydra config, apply its precision, run its task, print its table.

python experiments/run.py                               # the paper's three schemes (table 1)
python experiments/run.py experiment=sweep_weights      # or stress_noise, stress_drift, sweep_thresholds, coverage
python experiments/run.py -m pdr.fusion.alpha=0.7,0.9   # a multirun; hydra/launcher=local_parallel | slurm
python experiments/run.py experiment=ipin_eval data=ipin data.path=DIR   # a real-data task (see configs/experiment)
"""

import sys

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig

from pdrjax.study.compose import register_schema, to_config
from pdrjax.study.tasks import apply_precision, run_task

register_schema()


@hydra.main(version_base="1.3", config_path="../configs", config_name="config")
def main(cfg: DictConfig) -> None:
    runtime = HydraConfig.get()
    out_dir = runtime.runtime.output_dir
    try:
        config = to_config(cfg)
        apply_precision(config)
        output = run_task(config, out_dir)
    except ValueError as error:
        print(f"error: {error}", file=sys.stderr)
        sys.exit(2)
    state = "loaded (already finished)" if output.skipped else "written"
    point = runtime.job.override_dirname or "(no overrides)"
    print(f"[{config.experiment.name}: {point}]")
    print(output.markdown)
    print(f"results {state} in {out_dir}")


if __name__ == "__main__":
    main()
