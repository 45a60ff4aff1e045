"""TLS: the client checks the server against the given roots."""

from __future__ import annotations

import asyncio

import pytest
from conftest import INIT_BOX

import bevtrack_client as bt
from bevtrack_client import AsyncClient, Client


def test_a_session_over_tls_with_the_servers_certificate(tls_server, frames):
    server, cert = tls_server
    with Client(server.grpc, root_certificates=cert) as client:
        with client.session(INIT_BOX, frames[0]) as session:
            assert session.track(frames[1]).seq == 1

    async def run() -> int:
        async with AsyncClient(f"https://{server.grpc}", root_certificates=cert) as client:
            async with await client.session(INIT_BOX, frames[0]) as session:
                return (await session.track(frames[1])).seq

    assert asyncio.run(run()) == 1


def test_an_untrusted_certificate_or_plaintext_is_refused(tls_server, frames):
    server, _ = tls_server
    for client in (Client(server.grpc, tls=True), Client(server.grpc)):
        with client, pytest.raises(bt.UnavailableError):
            client.session(INIT_BOX, frames[0])


def test_a_scheme_that_contradicts_tls_is_a_value_error():
    with pytest.raises(ValueError, match="http://"):
        Client("http://127.0.0.1:1", tls=True)
