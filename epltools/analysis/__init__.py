"""Offline analysis of POWERLINK captures: cycles, jitter, PReq→PRes, NMT timeline.

`analyse(path)` reads a pcap/pcapng once, gathers the header octets of every frame into numpy
columns (`table`), and computes every figure over those columns (`cycles`, `nmt`); `report`
shows the result as a table or JSON, `plot` as histograms.
"""
from epltools.analysis.capture import CaptureError
from epltools.analysis.report import LatencyReport, NoPowerlinkError, analyse

__all__ = ["CaptureError", "LatencyReport", "NoPowerlinkError", "analyse"]
