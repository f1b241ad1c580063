# Primary config. Every group is validated against the structured schema pdrjax.study.config.Config
# (registered as "schema" by pdrjax.study.compose.register_schema): an unknown key or a wrong type fails
# at compose time, also when added with "+". experiment.task picks the task (pdrjax.study.TASKS).
defaults:
  - schema
  - sim: paper
  - magnetics: paper
  - pdr: paper
  - data: none
  - study: default
  - experiment: paper
  - reading: ours
  - _self_

hydra:
  job:
    chdir: false
  # Deterministic output directories: rerunning the same experiment (or the same multirun) finds its
  # finished results and chunks there and recomputes nothing.
  run:
    dir: outputs/${experiment.name}/${hydra.job.override_dirname}
  sweep:
    dir: multirun/${experiment.name}
    subdir: ${hydra.job.override_dirname}
  job_logging:
    loggers:
      jax:
        level: WARNING
