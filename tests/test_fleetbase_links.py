"""The one link layer (fleetbase.links) on loopback: which link a URL opens, a
UDP pair exchanging datagrams (what gcs and the simulated rovers both use), and
set-up failures reported as LinkError naming the URL. TCP and serial links
against a real peer: tests/test_gcs_links_tcp_serial.py."""

from __future__ import annotations

import queue
import socket

import pytest

from fleetbase.links import LinkError, SerialLink, TcpLink, UdpLink, ZenohRoverLink, open_link
from fleetbase.ports import free_port
from fleetbase.urls import TcpUrl, UdpInUrl, UdpOutUrl, ZenohUrl, parse_url


def test_open_link_picks_the_link_of_the_endpoint():
    link = open_link(parse_url("udpin://127.0.0.1:0"))
    try:
        assert isinstance(link, UdpLink) and link.local_port > 0 and link.state == "listening"
    finally:
        link.close()
    out = open_link(parse_url("udp://127.0.0.1:14999"))
    try:
        assert isinstance(out, UdpLink) and out.state == "sending"
    finally:
        out.close()
    tcp = open_link(TcpUrl("127.0.0.1", 1))
    assert isinstance(tcp, TcpLink) and not tcp.datagrams  # connects only when started
    assert isinstance(open_link(ZenohUrl("f", 1), zenoh_session=object()), ZenohRoverLink)


def test_a_zenoh_url_without_a_session_is_a_link_error():
    with pytest.raises(LinkError, match="zenoh://f/1"):
        open_link(ZenohUrl("f", 1))


def test_a_port_in_use_is_a_link_error_naming_the_url():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
        with pytest.raises(LinkError, match=f"udpin://127.0.0.1:{port}"):
            UdpLink(UdpInUrl("127.0.0.1", port))


def test_a_missing_serial_device_is_a_link_error_naming_the_url():
    pytest.importorskip("serial")
    with pytest.raises(LinkError, match="/dev/does-not-exist"):
        SerialLink(parse_url("serial:///dev/does-not-exist?baud=57600"))


def test_udp_pair_on_loopback_both_ways():
    """udpin answers whoever sent last; udpout sends to its host and hears the replies."""
    got_in: queue.Queue = queue.Queue()
    got_out: queue.Queue = queue.Queue()
    port = free_port(socket.SOCK_DGRAM)
    server = UdpLink(UdpInUrl("127.0.0.1", port))
    client = UdpLink(UdpOutUrl("127.0.0.1", port))
    try:
        server.start(lambda data, rx: got_in.put((data, rx)))
        client.start(lambda data, rx: got_out.put((data, rx)))
        server.send(b"nobody yet")  # no peer: dropped, no error
        client.send(b"hello")
        data, rx_s = got_in.get(timeout=10.0)
        assert data == b"hello" and rx_s > 0
        assert server.state == f"peer 127.0.0.1:{client.local_port}"
        server.send(b"back")
        assert got_out.get(timeout=10.0)[0] == b"back"
    finally:
        client.close()
        server.close()
    server.close()  # idempotent


@pytest.mark.parametrize("kind", [socket.SOCK_STREAM, socket.SOCK_DGRAM])
def test_free_port_can_be_bound(kind):
    port = free_port(kind)
    assert 0 < port < 65536
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", port))
