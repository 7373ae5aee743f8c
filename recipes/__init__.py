"""The hydra training recipes and their shared parts, a package so that each recipe's factories have their own
name (``recipes.ibrl.utils``, ``recipes.rlpd.utils``) and both read ``recipes.common``.

Run a recipe as a script (``python recipes/ibrl/ibrl.py ...``, it puts the repository root on ``sys.path``) or
call its loop in process (``recipes.common.train.train``, see ``tests/test_recipes.py``).
"""
