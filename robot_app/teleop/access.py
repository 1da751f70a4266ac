"""Who may open a local page server (the drawing pad, the studio): addresses, token, Origin.

Small functions that any of the app's HTTP + WebSocket servers reuse:

- `lan_addresses` / `page_urls`: the URLs to print for a bind address (one per LAN address of
  the machine plus ``localhost`` for ``0.0.0.0``), each with the session token;
- `token_ok`: the constant-time token check every request goes through;
- `origin_matches_host`: a WebSocket upgrade is accepted when its Origin is the page's own
  origin, i.e. ``http://`` + the Host header the request was sent to (so a page opened
  through any address of the machine can connect, and a page of another site cannot);
- `forbidden_page`: the 403 page that tells a person what to do.
"""

import fcntl
import hmac
import html
import socket
import struct
from urllib.parse import parse_qs, urlsplit

ANY_HOSTS = ("0.0.0.0", "", "::")  # bind addresses that mean every interface
SIOCGIFADDR = 0x8915  # Linux ioctl: an interface's IPv4 address


def _interface_ipv4(name: str):
    """The IPv4 address of one network interface, or None (no address, not Linux)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            packed = fcntl.ioctl(s.fileno(), SIOCGIFADDR, struct.pack("256s", name.encode()[:15]))
        except OSError:
            return None
    return socket.inet_ntoa(packed[20:24])


def _routed_ipv4():
    """The address this machine would send from to a LAN peer (no packet is sent), or None."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.connect(("10.255.255.255", 1))
            return s.getsockname()[0]
        except OSError:
            return None


def lan_addresses() -> list:
    """The machine's non-loopback IPv4 addresses, in interface order (empty if it has none)."""
    found = []
    try:
        names = [name for _, name in socket.if_nameindex()]
    except OSError:
        names = []
    for ip in [_interface_ipv4(n) for n in names] + [_routed_ipv4()]:
        if ip and not ip.startswith("127.") and ip != "0.0.0.0" and ip not in found:
            found.append(ip)
    return found


def page_urls(host: str, port: int, token: str, path: str = "/") -> list:
    """The URLs a person can open for a server bound to `host`:`port`, token included.

    ``0.0.0.0`` (every interface): one per LAN address, then ``localhost``; another address:
    just that one.
    """
    hosts = lan_addresses() + ["localhost"] if host in ANY_HOSTS else [host]
    return [f"http://{_bracket(h)}:{port}{path}?token={token}" for h in hosts]


def _bracket(host: str) -> str:
    return f"[{host}]" if ":" in host else host


def token_ok(request_path: str, token: str) -> bool:
    """Whether a request path's ``?token=`` is the session token (constant-time compare); False for a broken path."""
    try:
        given = parse_qs(urlsplit(request_path).query).get("token", [""])[0]
    except ValueError:  # e.g. "//[" (an unclosed IPv6 host)
        return False
    return hmac.compare_digest(given.encode(), token.encode())


def origin_matches_host(origin, host) -> bool:
    """Whether a WebSocket upgrade's Origin header is the origin of the page it was sent to.

    The page opens ``ws://`` + ``location.host``, so its upgrade carries ``Host: <that>`` and
    ``Origin: http://<that>``. A missing header never matches.
    """
    if not origin or not host:
        return False
    return origin.strip().lower() == f"http://{host.strip().lower()}"


def forbidden_page(what: str = "this page") -> bytes:
    """The 403 page (HTML): why, and what to do."""
    return (f"<!doctype html><html lang='en'><head><meta charset='utf-8'><title>403: the recorder's token is "
            f"needed</title></head><body style='font: 16px/1.5 system-ui, sans-serif; max-width: 40em; "
            f"margin: 3em auto'><h1>403: {html.escape(what)} needs the recorder's token</h1>"
            f"<p>Open the address that the recorder printed in its terminal, the whole line after "
            f"<code>open</code>, including its <code>?token=...</code> part. Each run of the recorder has a new "
            f"token; an address from an earlier run no longer works.</p></body></html>\n").encode()
