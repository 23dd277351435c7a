"""Tools built on the nodes: the run orchestration, the report's matrix, sweeps and tuning on
Dask, the fault campaign, the fault-injecting gateway and third node, the monitor, the
benchmarks, private network namespaces."""
