"""CityFlow's engine, exactly, run by fuzzylight's sim-world.

``fuzzylight.Engine(config_file, thread_num=1)`` behaves like ``cityflow.Engine``: the same
config JSON, methods, arguments, return types and semantics (CITYFLOW_MODEL.md §1.11), so

    import fuzzylight as cityflow

is all a CityFlow script changes. Additions: ``Engine.state_hash()`` (the hash the
``fuzzylight`` CLI reports), ``Engine.metrics()`` (log-ATT, engine ATT, …) and
``Engine.signals()`` (each signalised intersection's lanes, phases and clearances).
Environments: ``fuzzylight.envs`` (PettingZoo ``ParallelEnv`` and Gymnasium ``Env``).
"""

from ._native import Archive, Engine, LoadError, __version__

__all__ = ["Archive", "Engine", "LoadError", "__version__"]
