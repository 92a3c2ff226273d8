"""Recipes that combine the torchrl_hgg pieces into the paper's experiments.

``hgg.py`` trains one run (HGG or HER), ``sweep.py`` runs several methods and
seeds, ``plot.py`` draws and tabulates their results; ``factories.py`` and
``progress.py`` are the recipe's building blocks. They are scripts of a
checkout, not part of the installed package: run them from the repository
(``python recipes/hgg.py``), which they put on ``sys.path`` to import each other.
"""
