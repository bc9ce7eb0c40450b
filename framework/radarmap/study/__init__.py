"""Parameter studies: sweeps of a config over a grid on Dask, their results and their figures.

- :mod:`radarmap.study.sweep`: planning a sweep, running it on Dask, resuming it
  (needs ``pip install 'radarmap[dask]'``).
- :mod:`radarmap.study.results`: the sweep folder's files, ``results.csv`` and ``curves.npz``.
- :mod:`radarmap.study.plots`: figures and a summary table of a sweep folder.

The submodules are not imported here, so that reading results needs neither Dask nor matplotlib.
"""
