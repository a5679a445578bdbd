"""Figures: route plots (paper Fig. 3) and learning curves (paper Fig. 4).

Pure functions from data to a matplotlib ``Figure`` on the Agg backend (no display
needed); the ``dldrl plot`` and ``dldrl curves`` commands read the inputs and save.
"""
