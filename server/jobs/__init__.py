"""Jobs: training, scoring and export work for the workers; the row in SQL is the truth about each."""
