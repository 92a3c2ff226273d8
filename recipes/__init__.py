"""Recipes that combine the torchrl_hgg pieces into the paper's experiments.

``hgg.py`` trains one run (HGG or HER), ``sweep.py`` runs several methods and
seeds, ``plot.py`` draws and tabulates their results; ``factories.py``,
``evaluation.py`` and ``progress.py`` are the recipe's building blocks.
"""
