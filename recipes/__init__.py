"""The PPO-UE training recipe (``python recipes/ppo_ue.py``) and its helpers.

Installed with the project (``pip install -e .``), so that the helpers are imported as
``recipes.<module>`` from the script, the tests and the worker processes of Hydra's launchers
alike, with no path set by hand.
"""

from recipes.runs.cores import register_resolvers

register_resolvers()  # ${cores:}, ${workers:...}, ${per_worker:...} in configs/
