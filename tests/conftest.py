"""Fixtures shared by the test modules: free ports for the systems a test runs."""

from __future__ import annotations

import socket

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
