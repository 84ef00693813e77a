"""``ctendo sweep``: studies over many cases (phantom seeds x noise seeds x configurations, or a
cohort of CT scans) on Dask, resumable, with a summary per axis."""
