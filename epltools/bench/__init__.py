"""Benchmarks (`eplcell bench codec|transport|pdo|latency|drive|plant|vision|panel`): the stack's
parts, and the appliances' where a benchmark spans several of them (a drive step beside the
panel's IK and the I/O node's safety relay; the plant driven by the I/O node's sequencer; the
vision PC against the panel's Modbus server). They sit here, not in an appliance, so that no
appliance imports another."""
