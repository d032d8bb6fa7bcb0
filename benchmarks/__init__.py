"""The benchmark scripts of metapg-gp (``metapg bench NAME`` or ``python benchmarks/NAME.py``).

Each script is a single file in CleanRL's manner: a ``# what is measured`` header, an ``Args``
dataclass of settings with a docstring per field (parsed by :mod:`benchmarks.settings`) and a
table printed at the end. ``gp/`` holds the parts of the GP benchmark.
"""
