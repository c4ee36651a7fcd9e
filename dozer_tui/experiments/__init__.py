"""Experiments at scale, headless: a grid of simulated lap sessions (parameters x seeds x
profiles) run on a process pool or a Dask cluster, and the tuning of a controller's gains.

`plan` (what to run), `run` (one run in a worker), `pool` (where runs run), `results`
(results.csv), `sweep` (a plan's runs into the results file), `aggregate` (over the seeds, and the
plots), `tune` (the gains search), `progress` (the bar on stderr). `dozer-tui sweep` and
`dozer-tui tune` drive them. Imports no textual: the pool's workers import this package.
"""
