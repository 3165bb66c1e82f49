"""safeneg-bench: can an agent learn safe behaviour from unlabeled demonstrations and a few
known-bad ones?

The modules follow the data's path: ``tasks`` -> ``data`` -> ``agents`` -> ``evaluation`` ->
``runs`` -> ``leaderboard`` -> ``cli``, each importing only from those before it and from the
modules every layer uses (``errors``, ``progress``, ``processes``); ``tests/test_layers.py``
checks it. Importing the package itself imports nothing heavy.
"""

__version__ = "0.1.0"
