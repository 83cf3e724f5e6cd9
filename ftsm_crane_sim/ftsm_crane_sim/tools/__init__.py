"""Tools over the core: command line, files, launch helpers."""
