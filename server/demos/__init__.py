"""Demos of a dataset: paged listing with sorting and filters, one demo, trajectory arrays for plots."""
