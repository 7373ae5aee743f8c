"""RLPD (Ball et al. 2023) and the IBRL repo's RLPD: ``rlpd.py`` (the hydra app), ``utils.py`` (its factories),
``config*.yaml``."""
