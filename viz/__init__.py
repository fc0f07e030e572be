"""viz — observers: the MCAP recorder, offline analysis and the paper's figures."""
