"""Exports: the selected demos of a ranking written into a new robomimic HDF5, downloaded over HTTP."""
