"""modelfirst: a Drake-based, model-first toolkit for deciding how a robot moves.

One import namespace over the layers of the design card, bottom to top (nothing imports
upward; ``tests/test_layers.py`` checks it):

- :mod:`modelfirst.systems` — plants and blocks (Drake LeafSystems), simulation and
  parameter-validation helpers;
- :mod:`modelfirst.planners` and :mod:`modelfirst.analysis` — independent of each other;
- :mod:`modelfirst.hw` — MAVLink link, bridge state machine and blocks, simulated boards;
- :mod:`modelfirst.diagrams` — scenarios, the ``modelfirst`` command line, benchmarks.

Importing ``modelfirst`` itself imports nothing else (no Drake).
"""
