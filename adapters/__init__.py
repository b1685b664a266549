"""Adapters: the missions of ``mission/`` seen through other libraries' APIs (optional extras).

``adapters.pettingzoo_env`` is a PettingZoo ``ParallelEnv`` (``pip install modn[pettingzoo]``,
docs/peers.md). An adapter sits beside the model, not inside it: ``mission/`` stays numpy only.
"""
