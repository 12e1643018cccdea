"""Monte Carlo campaigns: sampling, the Dask runner, the Parquet store, reports, replay."""
