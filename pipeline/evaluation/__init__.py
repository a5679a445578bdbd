"""The evaluation harness behind ``dldrl evaluate`` (paper Section V, Tables II-IV, Figs. 6-7).

* :mod:`pipeline.evaluation.grid`: the grid file (methods x V x N x decode settings)
  as frozen, validated dataclasses.
* :mod:`pipeline.evaluation.runner`: test instances, the resumable per-cell cache,
  solving through the ``dldrl solve`` registry (classical methods over a process
  pool), and the checker's verdict on every solution.
* :mod:`pipeline.evaluation.report`: the tables (Markdown and CSV, with eq. 20's gap),
  the generalisation plot and the MLflow run.
"""
