"""Datasets: uploaded robomimic files, checked, stored in the blob store and indexed in SQL."""
