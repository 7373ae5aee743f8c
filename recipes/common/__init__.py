"""What the recipes share: the factories that read a hydra config (``utils``), the training loop with its
checkpoints (``train``), and the config groups ``conf/{env,reward,logger}/`` with ``conf/base.yaml``.

Importing this package registers ``conf/`` in hydra's ``ConfigStore`` (``base`` and the options of the ``env``,
``reward`` and ``logger`` groups), so that every recipe config, wherever it lives, starts with
``defaults: [base, _self_]``: hydra's ``hydra.searchpath`` cannot do it, since a config that names it cannot be
another config's default (``config_td3_bc`` extends ``config_td3``). The recipes import it before hydra
composes; so must a caller of hydra's compose API (``import recipes.common``).
"""
from __future__ import annotations

from pathlib import Path

CONF = Path(__file__).parent / "conf"


def register_configs() -> None:
    """Stores ``conf/base.yaml`` as ``base`` and ``conf/<group>/<option>.yaml`` as ``<group>/<option>`` in
    hydra's ``ConfigStore`` (idempotent)."""
    from hydra.core.config_store import ConfigStore
    from omegaconf import OmegaConf

    store = ConfigStore.instance()
    for path in sorted(CONF.rglob("*.yaml")):
        group = path.parent.relative_to(CONF).as_posix()
        store.store(name=path.stem, node=OmegaConf.load(path), group=None if group == "." else group)


register_configs()
