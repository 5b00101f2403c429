"""From logs to results: statistics, the thesis's figures, summaries and videos."""
