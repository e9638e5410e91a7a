"""One run, end to end: resolve a config, run its chunk loop, record its files, check its health."""
