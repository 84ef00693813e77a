"""``ctendo sweep``: studies over many cases (phantom seeds x noise seeds x configurations, or a
cohort of CT scans) on Dask, resumable, with a summary per axis."""

CONNECT_TIMEOUT_S = 20.0  # a scheduler that has not answered by then is not coming (a batch job's may need longer: --connect-timeout)
