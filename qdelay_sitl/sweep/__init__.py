"""Campaigns: a grid of runs from one TOML (``campaign.py``), run on this machine or on Dask (``execute.py``),
written as they finish and resumable (``store.py``), summarised per controller along each axis (``report.py``)."""
