"""Robustness campaigns: many seeded one-process runs, on a local pool or a Dask cluster.

- :mod:`sitl.campaign.spec`: the campaigns (what each run draws from its seed) and the criteria;
- :mod:`sitl.campaign.run`: one run from its inputs to its table row (what a worker executes);
- :mod:`sitl.campaign.engine`: the local process pool or Dask, submit then collect as completed;
- :mod:`sitl.campaign.report`: the table, the report and its figures;
- :mod:`sitl.campaign.cli`: ``tricopter-sim campaign`` and ``tricopter-sim replay``.
"""
