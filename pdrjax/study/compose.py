"""The configuration from Python, as the entry point composes it: `compose(overrides) -> Config`.

>>> config = compose(["experiment=sweep_weights", "study.num_walks=5"])  # doctest: +SKIP

Hydra is imported here only (the rest of the library never sees a ``DictConfig``). Composition is strict:
besides Hydra's own schema checks, a key that the schema does not have fails even when added with
``+`` (Hydra's hint for a typo), naming the key and the keys that exist (`check_keys`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from pathlib import Path

from pdrjax.study.config import Config, validate

__all__ = ["CONFIG_DIR", "check_keys", "compose", "register_schema", "to_config"]

CONFIG_DIR = Path(__file__).resolve().parents[2] / "configs"
"""The repository's ``configs/`` (pdrjax is installed editable from its checkout)."""


def register_schema() -> None:
    """Register `Config` as the structured schema ``schema`` the primary config's defaults list names."""
    from hydra.core.config_store import ConfigStore

    ConfigStore.instance().store(name="schema", node=Config)


def _check(node, schema, path: str) -> None:
    from omegaconf import DictConfig

    if not isinstance(node, DictConfig) or not dataclasses.is_dataclass(schema):
        return
    fields = {f.name: f for f in dataclasses.fields(schema)}
    for key in node.keys():
        if key not in fields:
            where = path or "the top level"
            raise ValueError(
                f"config: unknown key {f'{path}.{key}' if path else key!r} (at {where} the keys are: "
                f"{', '.join(sorted(fields))}); check the spelling of the override"
            )
        default = (
            fields[key].default_factory if fields[key].default_factory is not dataclasses.MISSING else None
        )
        child = default() if callable(default) else fields[key].default
        _check(
            node[key],
            type(child) if dataclasses.is_dataclass(child) else None,
            f"{path}.{key}" if path else key,
        )


def check_keys(cfg) -> None:
    """Refuse keys the schema does not have (Hydra accepts ``+group.key=value`` for any key)."""
    _check(cfg, Config, "")


def to_config(cfg) -> Config:
    """A composed ``DictConfig`` as a validated `Config` (strict keys, then the schema's and `validate`'s
    checks)."""
    from omegaconf import OmegaConf

    check_keys(cfg)
    config = OmegaConf.to_object(cfg)
    validate(config)
    return config


def compose(overrides: Sequence[str] = (), *, config_dir: str | Path | None = None) -> Config:
    """The `Config` that ``python experiments/run.py OVERRIDES`` would run (no output folder, no job)."""
    from hydra import compose as hydra_compose
    from hydra import initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    register_schema()
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(Path(config_dir or CONFIG_DIR)), version_base="1.3"):
        cfg = hydra_compose(config_name="config", overrides=list(overrides))
    GlobalHydra.instance().clear()
    return to_config(cfg)
