"""``shoal sweep``: one scenario over a grid of ``--set`` values and seeds.

- ``grid``: parsing ``--grid`` and spec files, expanding and validating every point;
- ``engines``: the unit of work (an engine and a list of runs), the engines that run it
  (``list[Scenario] -> list[Trace]``: scalar, batched), how the batched engine's runs are
  cut into units, the recording run;
- ``metrics``: a run's metrics from its ``Trace``, as ``shoal analyze`` defines them;
- ``backends``: local processes or a Dask distributed cluster;
- ``table``: ``runs.csv`` (appended as runs complete, the resume key), ``runs.parquet``;
- ``report``: the summary table and the plots; ``reference``: closed-form predictions.
"""
