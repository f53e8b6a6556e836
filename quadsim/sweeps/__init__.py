"""Sweeps: many ordinary flights over a grid or random samples of ``quadsim fly`` settings.

:mod:`~quadsim.sweeps.spec` (the TOML spec and its flights), :mod:`~quadsim.sweeps.settings`
(a flight's settings are fly's options), :mod:`~quadsim.sweeps.metrics` (per-flight numbers),
:mod:`~quadsim.sweeps.flight` (one flight on a worker, set-up cached), :mod:`~quadsim.sweeps.execute`
(Dask: local cores or a cluster), :mod:`~quadsim.sweeps.results` (the CSV table, resumable) and
:mod:`~quadsim.sweeps.plot` (summary plots).
"""
