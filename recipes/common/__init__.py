"""What the recipes share: the factories that read a hydra config (``utils``), the training loop with its
checkpoints (``train``), and the config groups ``conf/{env,reward,logger}/`` with ``conf/base.yaml``.

:func:`register_configs` stores ``conf/`` in hydra's ``ConfigStore`` (``base`` and the options of the ``env``,
``reward`` and ``logger`` groups), so that every recipe config, wherever it lives, starts with
``defaults: [base, _self_]``: hydra's ``hydra.searchpath`` cannot do it, since a config that names it cannot be
another config's default (``config_td3_bc`` extends ``config_td3``). Each recipe script calls it where it
starts, before ``@hydra.main`` composes; a caller of hydra's compose API uses :func:`compose_recipe`, which
calls it. Importing the package registers nothing.
"""
from __future__ import annotations

from pathlib import Path

CONF = Path(__file__).parent / "conf"


def register_configs() -> None:
    """Stores ``conf/base.yaml`` as ``base``, ``conf/<group>/<option>.yaml`` as ``<group>/<option>`` and the
    typed schemas (:mod:`recipes.common.schema`: ``ibrl_schema``, ``rlpd_sac_schema``, ``rlpd_td3_schema``,
    ``bc_schema``) in hydra's ``ConfigStore`` (idempotent)."""
    from hydra.core.config_store import ConfigStore
    from omegaconf import OmegaConf

    from recipes.common.schema import SCHEMAS

    store = ConfigStore.instance()
    for path in sorted(CONF.rglob("*.yaml")):
        group = path.parent.relative_to(CONF).as_posix()
        store.store(name=path.stem, node=OmegaConf.load(path), group=None if group == "." else group)
    for name, schema in SCHEMAS.items():  # each recipe config's first default: its typed schema
        store.store(name=name, node=schema)



def compose_recipe(recipe: str, config_name: str = "config", overrides: list[str] | tuple[str, ...] = ()):
    """The config a recipe script gets from ``@hydra.main``, through hydra's compose API (tests, benchmarks,
    experiments that run a recipe's parts in process).

    Args:
        recipe: the recipe's folder under ``recipes/`` (``"rlpd"``, ``"ibrl"``, ``"bc"``).
        config_name: its config (``--config-name``).
        overrides: hydra overrides.

    Examples:
        >>> cfg = compose_recipe("rlpd", "config_td3_bc", ["demos.path=outputs/demos/metaworld_drawer-open"])
        >>> cfg.optim.bc_coef
        0.1
    """
    from hydra import compose, initialize_config_dir

    register_configs()
    with initialize_config_dir(config_dir=str(CONF.parents[1] / recipe), version_base="1.3"):
        return compose(config_name=config_name, overrides=list(overrides))
