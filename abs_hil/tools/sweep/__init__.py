"""Sweeps: a spec's runs on a Dask cluster with their results in Parquet (spec, engine), the
report on them (report), and gain tuning with Optuna over them (tune)."""
