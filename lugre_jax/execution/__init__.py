"""Where a sweep's members are solved: sessions (a compiled solve over segments of
members), the executors that run them (in this process, local worker processes, a Dask
cluster) with one failure policy, the worker processes themselves, and the progress bar.

It knows segments of members and the solve's spec, never a sweep's config or its store:
`sweep/` hands it segments and saves the rows that come back. A worker process imports
this package's modules, never `sweep/` (pandas' and SciPy's share of the engine), so it
starts sooner.
"""
