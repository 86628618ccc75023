"""app.origin_guard: which Host / Origin headers the view lets in, and that the guard really
sits in front of viser (its internals are patched: these fail loudly if viser changes).
The guarded view against real sockets is in tests/test_view.py."""

import inspect

import pytest
from websockets.datastructures import Headers

from app import origin_guard
from app.origin_guard import (LOOPBACK_NAMES, OriginGuard, OriginGuardError, allowed_authorities, refusal_reason,
                              served_names, viser_server_with_guard)

P = 8123
LOOPBACK = allowed_authorities(served_names("127.0.0.1"), P)


def _headers(**values) -> Headers:
    headers = Headers()
    for key, value in values.items():
        for one in value if isinstance(value, list) else [value]:
            headers[key] = one
    return headers


@pytest.mark.parametrize("host", ["127.0.0.1", "localhost", "::1", "127.0.0.2"])
def test_a_loopback_server_answers_to_every_loopback_name(host):
    assert served_names(host) == frozenset(LOOPBACK_NAMES)


def test_a_server_bound_to_an_address_answers_to_that_address_only():
    assert served_names("192.168.1.20") == {"192.168.1.20"}
    assert served_names("Robot.Local") == {"robot.local"}
    assert served_names("fe80::1") == {"[fe80::1]"}
    assert set(LOOPBACK_NAMES) < served_names("0.0.0.0")  # every interface: loopback and this machine's names


@pytest.mark.parametrize("host, origin", [
    ("127.0.0.1:8123", "http://127.0.0.1:8123"),
    ("localhost:8123", "http://localhost:8123"),
    ("[::1]:8123", "http://[::1]:8123"),
    ("LOCALHOST:8123", "http://localhost:8123/"),
    ("127.0.0.1:8123", None),  # not a browser (a script): no Origin, the Host decides
])
def test_the_views_own_page_is_let_in(host, origin):
    headers = _headers(Host=host) if origin is None else _headers(Host=host, Origin=origin)
    assert refusal_reason(headers, LOOPBACK) is None


@pytest.mark.parametrize("host, origin, why", [
    ("evil.example:8123", "http://evil.example:8123", "Host 'evil.example:8123'"),  # DNS rebinding
    ("evil.example", None, "Host 'evil.example'"),
    ("127.0.0.1:8123", "http://evil.example", "Origin 'http://evil.example'"),  # another site's page
    ("127.0.0.1:8123", "null", "Origin 'null'"),  # a file:// page or a sandboxed frame
    ("127.0.0.1:8123", "http://127.0.0.1:9999", "Origin"),  # another server on this machine
    ("127.0.0.1:9999", "http://127.0.0.1:9999", "Host"),
    ("127.0.0.1:8123", "ftp://127.0.0.1:8123", "Origin"),
    ("127.0.0.1:8123", ["http://127.0.0.1:8123", "http://evil.example"], "2 Origin headers"),
    (["127.0.0.1:8123", "evil.example"], None, "2 Host headers"),
    (None, None, "0 Host headers"),
])
def test_other_sites_are_refused_and_told_why(host, origin, why):
    values = {key: value for key, value in (("Host", host), ("Origin", origin)) if value is not None}
    reason = refusal_reason(_headers(**values), LOOPBACK)
    assert reason is not None and why in reason


def test_nothing_is_let_in_before_the_port_is_known():
    assert OriginGuard("127.0.0.1").allowed() == frozenset()
    on_80 = OriginGuard("127.0.0.1", 80).allowed()  # port 80 may go unwritten
    assert "127.0.0.1:80" in on_80 and "localhost" in on_80


def test_viser_still_starts_its_server_the_way_the_guard_patches():
    """viser 1.1.1: WebsockServer._background_worker passes its file server as process_request to
    websockets.asyncio.server.serve; the guard wraps that call. If this fails, re-read
    viser/infra/_infra.py and fix app/origin_guard.viser_server_with_guard."""
    import viser.infra._infra as infra

    source = inspect.getsource(infra.WebsockServer._background_worker)
    assert "websockets.asyncio.server.serve(" in source and "process_request=" in source
    assert "def viser_http_server(" in source


def test_a_viser_that_starts_its_server_another_way_is_an_error(monkeypatch):
    import viser

    stopped = []

    class OtherViser:  # a viser whose server never calls websockets.asyncio.server.serve
        def __init__(self, host, port, **kwargs):
            pass

        def stop(self):
            stopped.append(True)

    monkeypatch.setattr(viser, "ViserServer", OtherViser)
    with pytest.raises(OriginGuardError, match="cannot refuse other sites"):
        viser_server_with_guard(OriginGuard("127.0.0.1"), "127.0.0.1", P)
    assert stopped == [True]
    import websockets.asyncio.server as ws_server

    assert ws_server.serve.__module__ == "websockets.asyncio.server"  # the patch is undone
    assert origin_guard._START_LOCK.acquire(blocking=False)
    origin_guard._START_LOCK.release()
