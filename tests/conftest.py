"""Shared fixtures. `segment`: the cell's POWERLINK segment in network namespaces (epltools.netns).

Default nodes are the cell's (240, 1, 2, 3); choose others with
``@pytest.mark.parametrize("segment", [{"nodes": (240, 1)}], indirect=True)`` (any keyword of
``epltools.netns.Segment``). Skips with the reason when namespaces cannot be built (not root, no ip).
"""
from __future__ import annotations

import pytest

from epltools import netns


@pytest.fixture
def segment(request: pytest.FixtureRequest):
    reason = netns.netns_unavailable_reason()
    if reason:
        pytest.skip(reason)
    kwargs = dict(getattr(request, "param", None) or {})
    kwargs.setdefault("prefix", "epltest")
    with netns.Segment(**kwargs) as seg:
        yield seg
