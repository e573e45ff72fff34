"""Where the console listens and who may control it: ``HOST:PORT`` parsing, the loopback
rule, the per-session token and the URLs printed for the operator."""

from __future__ import annotations

import hmac
import ipaddress
import secrets
from dataclasses import dataclass

from visemecap.errors import VisemecapError

DEFAULT_ADDRESS = "127.0.0.1:8765"
LOCAL_NAMES = ("localhost",)


class ConsoleAddressError(VisemecapError):
    """``--console`` names an address that can not or may not be used (usage error)."""

    exit_code = 2


def is_loopback(host: str) -> bool:
    if host.lower() in LOCAL_NAMES:
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


@dataclass(frozen=True)
class ConsoleAddress:
    """A parsed ``HOST:PORT`` (``port`` 0: any free port)."""

    host: str
    port: int

    @classmethod
    def parse(cls, text: str, allow_remote: bool = False) -> ConsoleAddress:
        """Parse ``HOST:PORT`` (``[::1]:PORT`` for IPv6). A host other than a loopback
        address needs ``allow_remote`` (``--console-bind``)."""
        host, sep, port = text.rpartition(":")
        if not sep or not host:
            raise ConsoleAddressError(
                f"--console {text!r}: expected HOST:PORT, e.g. {DEFAULT_ADDRESS}"
            )
        try:
            port_n = int(port)
        except ValueError:
            port_n = -1
        if not 0 <= port_n <= 65535:
            raise ConsoleAddressError(f"--console {text!r}: port must be 0-65535 (0 = any free)")
        host = host.strip("[]")
        if not is_loopback(host) and not allow_remote:
            raise ConsoleAddressError(
                f"--console {text!r}: {host} is not a loopback address, so anyone who can reach "
                "this machine could watch the cameras; add --console-bind to mean it, or use "
                "127.0.0.1"
            )
        return cls(host, port_n)


def new_token() -> str:
    """A fresh per-session control token (128 random bits, URL-safe)."""
    return secrets.token_urlsafe(16)


def token_matches(given: str | None, token: str) -> bool:
    """Constant-time comparison (a timing difference must not reveal the token)."""
    return given is not None and hmac.compare_digest(given.encode(), token.encode())


def url_host(host: str) -> str:
    """The host as written in a URL (IPv6 in brackets; the wildcard as the loopback)."""
    if host in ("0.0.0.0", ""):
        return "127.0.0.1"
    if host == "::":
        return "[::1]"
    return f"[{host}]" if ":" in host else host
