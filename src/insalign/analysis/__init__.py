"""Analysis of results files: consistency statistics, verdicts, summaries (pure functions, no printing)."""
