"""Component benchmarks (`eplcell bench codec|transport|pdo|latency`)."""
