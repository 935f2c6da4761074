"""The CN swarm (epltools.swarm) and the scale benchmark (epltools.bench.scale)."""
