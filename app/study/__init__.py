"""Studies: many logs through one pipeline, per session and in aggregate, here or on Dask (Qt-free).

``session`` is the unit of work (one log), ``run`` schedules it (in process or
on a Dask cluster), ``aggregate`` combines sessions, ``plots`` and ``report``
make the HTML report. docs/study.md says how to run one on a cluster.
"""
