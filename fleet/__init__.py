"""fleet — composition: the in-process runner and the ``shoal`` command line."""
