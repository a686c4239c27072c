"""Fixtures shared by the test modules: free ports for the systems a test runs, and a busy machine."""

from __future__ import annotations

import socket
import subprocess
import sys

import pytest
from ports import free_port_block

_handed_out: set[int] = set()  # every port a test of this run was given, whatever its kind


@pytest.fixture(scope="module")
def port_block():
    """port_block(above=1, below=0, host="0.0.0.0", kind=socket.SOCK_DGRAM): a base port P with
    P − below … P + above − 1 free on `host` (see ports.free_port_block) and none of them given to a
    test of this run before, so that the systems of one test, or of a module-wide fixture and a test
    beside it, never share a port. Module-scoped, so that module-wide fixtures can ask for ports too."""

    def allocate(above: int = 1, below: int = 0, host: str = "0.0.0.0", kind: int = socket.SOCK_DGRAM) -> int:
        for _ in range(100):
            base = free_port_block(above, below, host, kind)
            block = set(range(base - below, base + above))
            if not block & _handed_out:
                _handed_out.update(block)
                return base
        raise RuntimeError(f"no free block of {below + above} ports that this run has not used")

    return allocate


HOGS = 4
"""CPU hogs beside a test that asks for `cpu_hogs`: more than this machine's 2 cores."""


@pytest.fixture
def cpu_hogs(request):
    """K pure-Python busy loops (nice 0) beside the test, K from its `hogs(K)` marker or `HOGS`: the
    busy machine users run this beside. Stopped after the test. Yields K."""
    marker = request.node.get_closest_marker("hogs")
    k = marker.args[0] if marker else HOGS
    procs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(k)]
    try:
        yield k
    finally:
        for proc in procs:
            proc.kill()
            proc.wait()
