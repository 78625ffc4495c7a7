"""Suggested orders of a dataset's demos by a label-free method (sparc, jerk, psd, ...), before any label exists."""
