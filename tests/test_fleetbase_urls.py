"""The one connection-URL parser (fleetbase.urls), used by gcs (rover URLs,
``gcs bridge --mavlink``) and sim (``python -m sim.rover --mavlink``): every
scheme and spelling, and every bad URL rejected with a message that names the
URL and what is wrong with it."""

from __future__ import annotations

import pytest

from fleetbase.errors import UserError
from fleetbase.links import LinkError
from fleetbase.urls import DEFAULT_BAUD, SerialUrl, TcpUrl, UdpInUrl, UdpOutUrl, UrlError, ZenohUrl, parse_url


@pytest.mark.parametrize("text, want", [
    ("zenoh://demo/3", ZenohUrl("demo", 3)),
    ("zenoh://fleet_a-1/255", ZenohUrl("fleet_a-1", 255)),
    ("udp://127.0.0.1:14550", UdpOutUrl("127.0.0.1", 14550)),
    ("udp:127.0.0.1:14550", UdpOutUrl("127.0.0.1", 14550)),
    ("udpout://10.0.0.2:14550", UdpOutUrl("10.0.0.2", 14550)),
    ("udpout:10.0.0.2:14550", UdpOutUrl("10.0.0.2", 14550)),
    ("UDP://host:1", UdpOutUrl("host", 1)),
    ("udp://[::1]:14550", UdpOutUrl("::1", 14550)),
    ("udpin://0.0.0.0:14550", UdpInUrl("0.0.0.0", 14550)),
    ("udpin:0.0.0.0:14550", UdpInUrl("0.0.0.0", 14550)),
    ("udpin:127.0.0.1:0", UdpInUrl("127.0.0.1", 0)),  # bind any free port
    ("tcp://localhost:5760", TcpUrl("localhost", 5760)),
    ("tcp:localhost:65535", TcpUrl("localhost", 65535)),
    ("serial:///dev/ttyUSB0?baud=57600", SerialUrl("/dev/ttyUSB0", 57600)),
    ("serial:///dev/ttyUSB0?baud=115200", SerialUrl("/dev/ttyUSB0", 115200)),
    ("serial:///dev/ttyACM0", SerialUrl("/dev/ttyACM0", DEFAULT_BAUD)),
    ("serial:/dev/ttyACM0", SerialUrl("/dev/ttyACM0", DEFAULT_BAUD)),
    ("serial://COM3?baud=9600", SerialUrl("COM3", 9600)),
])
def test_every_scheme_parses_into_its_endpoint(text, want):
    got = parse_url(text)
    assert got == want
    assert parse_url(str(got)) == got  # str() is a URL that parses back


@pytest.mark.parametrize("text, datagrams", [
    ("zenoh://f/1", True), ("udp://h:1", True), ("udpin://h:1", True), ("tcp://h:1", False),
    ("serial:///dev/ttyS0", False),
])
def test_endpoints_say_whether_they_carry_whole_frames(text, datagrams):
    assert parse_url(text).datagrams is datagrams


@pytest.mark.parametrize("text, message", [
    ("", "empty"),
    ("   ", "empty"),
    ("http://x:1", "unknown scheme 'http'"),
    ("localhost:14550", "unknown scheme 'localhost'"),
    ("14550", "unknown scheme"),
    ("zenoh:demo/1", "zenoh://FLEET/SYSID"),
    ("zenoh://demo", "zenoh://FLEET/SYSID"),
    ("zenoh://de mo/1", "invalid fleet name"),
    ("zenoh:///1", "invalid fleet name"),
    ("zenoh://demo/0", "invalid sysid"),
    ("zenoh://demo/01", "invalid sysid"),
    ("zenoh://demo/256", "invalid sysid"),
    ("zenoh://demo/x", "invalid sysid"),
    ("udp://host", "HOST:PORT"),
    ("udp://:14550", "HOST:PORT"),
    ("udpin://", "HOST:PORT"),
    ("udp://host:x", "port 'x' is not a number"),
    ("udp://host:", "is not a number"),
    ("tcp://host:70000", "out of range"),
    ("udp://host:0", "out of range"),
    ("tcp://host:0", "out of range"),
    ("udpin://host:-1", "out of range"),
    ("tcp://host:5760/path", "unexpected path or query"),
    ("udp://host:1?x=1", "unexpected path or query"),
    ("udp://a/b:1", "unexpected path or query"),
    ("serial://ttyUSB0", "serial:///dev/DEVICE"),
    ("serial://", "serial:///dev/DEVICE"),
    ("serial:///dev/ttyUSB0?baud=fast", "baud must be a positive integer"),
    ("serial:///dev/ttyUSB0?baud=", "baud must be a positive integer"),
    ("serial:///dev/ttyUSB0?baud=0", "baud must be a positive integer"),
    ("serial:///dev/ttyUSB0?baud=-9600", "baud must be a positive integer"),
    ("serial:///dev/ttyUSB0?speed=9600", "unknown option(s) ['speed']"),
])
def test_bad_urls_name_the_url_and_what_is_wrong(text, message):
    with pytest.raises(UrlError) as e:
        parse_url(text)
    assert message in str(e.value) and repr(text) in str(e.value)


def test_a_non_string_is_a_bad_url_too():
    with pytest.raises(UrlError, match="connection URL None: empty"):
        parse_url(None)  # type: ignore[arg-type]


def test_a_bad_url_is_a_user_error_and_a_link_failure_is_not():
    with pytest.raises(UrlError) as e:
        parse_url("ftp://x:1")
    assert isinstance(e.value, UserError) and e.value.exit_code == 2
    assert isinstance(e.value, ValueError)  # callers that validate arguments catch ValueError
    assert not issubclass(LinkError, UserError)  # a port in use or a device gone: exit code 1


@pytest.mark.parametrize("text, message", [
    ("tcp:1.2.3.4:5", "UDP only"),
    ("serial:///dev/ttyUSB0", "UDP only"),
    ("zenoh://f/1", "UDP only"),
    ("udpout:host", "HOST:PORT"),
    ("udpin:host:99999", "out of range"),
])
def test_sim_rover_mavlink_url_goes_through_the_same_parser(text, message):
    from sim.rover import parse_mavlink_url

    with pytest.raises(UrlError) as e:
        parse_mavlink_url(text)
    assert "--mavlink" in str(e.value) and repr(text) in str(e.value) and message in str(e.value)
    assert parse_mavlink_url("udpout:127.0.0.1:14550") == UdpOutUrl("127.0.0.1", 14550)
    assert parse_mavlink_url("udpin://0.0.0.0:0") == UdpInUrl("0.0.0.0", 0)
