"""Tools around the POWERLINK stack, kept out of it: test hosts in network namespaces, pcap
files and capture analysis, the scapy oracle, bare nodes and benchmarks. The stack (epl)
imports none of this."""
