"""Learning to Discern (Kuhar et al., CoRL 2023) as a plain library: arrays in, scores out.

No HTTP, no SQL, no queue: the service and the CLI call `fit` and `score` (see `pipeline.py`).
"""
