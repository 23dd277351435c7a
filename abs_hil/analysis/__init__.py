"""Analysis of stops and recordings: KPIs from logs, time-series files, figures, the paper's
report."""
