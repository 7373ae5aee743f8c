"""IBRL (Hu et al. 2024): ``ibrl.py`` (the hydra app), ``utils.py`` (its factories), ``config.yaml``."""
