"""Sweeps: many ordinary flights over a grid or random samples of ``quadsim fly`` settings.

``spec`` (the TOML spec and its flights), ``settings`` (a flight's settings are fly's options),
``metrics`` (per-flight numbers), ``flight`` (one flight on a worker, set-up cached), ``execute``
(Dask: the local cores or a cluster), ``results`` (the CSV table, resumable) and ``plot``
(summary plots). The command is :mod:`quadsim.cli.sweep`; the package lives under ``cli`` because
a flight is wired from fly's options like ``quadsim fly`` (``quadsim`` itself never imports the
controllers).
"""
