"""Analysis of run logs: the report, its plots and the statistics they share."""
