"""The viewer's loopback server (pincal.outputs.viewer_page.serve_page): Host check, HEAD, clients that go away.

Each test spawns the server on a free port (port 0, the URL read from its first line) in its own
process and terminates it with SIGTERM.
"""

from __future__ import annotations

import http.client
import signal
import socket
import struct
import subprocess
import sys
import time
from collections.abc import Iterator

import pytest

from pincal.outputs.viewer_page import allowed_host

#: Large enough that writing it to a client that has gone fails mid-answer.
PAGE_BYTES = 8_000_000
SERVER = (
    "from pincal.outputs.viewer_page import serve_page\n"
    f"raise SystemExit(serve_page(b'<!DOCTYPE html>' + b'x' * {PAGE_BYTES - 15}, 0))\n"
)


class Server:
    """A viewer server in a child process."""

    def __init__(self) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-c", SERVER], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )
        line = self.proc.stdout.readline()
        assert line.startswith("viewer at http://127.0.0.1:"), line + self.proc.stderr.read()
        self.port = int(line.split("127.0.0.1:")[1].split("/")[0])

    def request(self, method: str, host: str | None, path: str = "/") -> tuple[int, dict[str, str], bytes]:
        """Status, headers and body of one request, with ``Host: host`` (none when None)."""
        conn = http.client.HTTPConnection("127.0.0.1", self.port, timeout=10)
        try:
            conn.putrequest(method, path, skip_host=True, skip_accept_encoding=True)
            if host is not None:
                conn.putheader("Host", host)
            conn.endheaders()
            r = conn.getresponse()
            return r.status, {k.lower(): v for k, v in r.getheaders()}, r.read()
        finally:
            conn.close()

    def raw(self, request: bytes) -> bytes:
        """Every byte the server sends back to ``request`` (it closes the connection after one answer)."""
        with socket.create_connection(("127.0.0.1", self.port), timeout=10) as s:
            s.sendall(request)
            chunks = []
            while chunk := s.recv(1 << 16):
                chunks.append(chunk)
        return b"".join(chunks)

    def stop(self) -> str:
        """SIGTERM; the exit status must be 0. Returns what the server printed on stderr."""
        self.proc.send_signal(signal.SIGTERM)
        try:
            _, err = self.proc.communicate(timeout=20)
        finally:
            self.proc.kill()
        assert self.proc.returncode == 0, err
        return err


@pytest.fixture()
def server() -> Iterator[Server]:
    s = Server()
    try:
        yield s
    finally:
        if s.proc.poll() is None:
            s.proc.kill()
            s.proc.wait()


def test_allowed_hosts_are_loopback_names_with_the_port():
    """127.0.0.1 and localhost, with the server's port or none; anything else (another name, port) is refused."""
    for host in ("127.0.0.1", "localhost", "127.0.0.1:8123", "LOCALHOST:8123", " localhost "):
        assert allowed_host(host, 8123), host
    for host in (None, "", "evil.example", "evil.example:8123", "127.0.0.1:8124", "localhost.evil.example", "[::1]"):
        assert not allowed_host(host, 8123), host


def test_the_page_is_served_only_to_loopback_hosts(server):
    """DNS rebinding: a request whose Host is another name (or port, or none) gets 403, never the page."""
    port = server.port
    for host in (f"127.0.0.1:{port}", f"localhost:{port}", "localhost", "127.0.0.1"):
        status, headers, body = server.request("GET", host)
        assert status == 200 and len(body) == PAGE_BYTES and body.startswith(b"<!DOCTYPE html>"), host
    for host in ("evil.example", f"evil.example:{port}", f"127.0.0.1:{port + 1}", f"rebind.127.0.0.1.nip.io:{port}"):
        status, _, body = server.request("GET", host)
        assert status == 403 and len(body) < 200 and b"x" * 100 not in body, host
    status, _, body = server.request("GET", None)
    assert status == 403 and b"127.0.0.1" in body
    assert server.request("GET", "localhost", "/secret")[0] == 404
    assert server.stop() == ""


def test_head_answers_the_headers_without_the_page(server):
    """HEAD of the page: 200 with the GET's Content-Length and type, and not one byte of body on the wire."""
    _, get_headers, _ = server.request("GET", "localhost")
    status, headers, body = server.request("HEAD", "localhost")
    assert status == 200 and body == b""
    assert headers["content-length"] == str(PAGE_BYTES) == get_headers["content-length"]
    assert headers["content-type"] == get_headers["content-type"] == "text/html; charset=utf-8"
    wire = server.raw(b"HEAD / HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n")
    head, _, rest = wire.partition(b"\r\n\r\n")
    assert head.startswith(b"HTTP/1.0 200") and rest == b""
    assert server.request("HEAD", "localhost", "/nope")[0] == 404
    assert server.request("HEAD", "evil.example")[0] == 403
    assert server.stop() == ""


def test_a_client_that_disconnects_leaves_no_traceback(server):
    """Clients that reset the connection mid-answer: the server prints nothing and keeps serving."""
    for _ in range(3):
        s = socket.create_connection(("127.0.0.1", server.port), timeout=10)
        s.sendall(b"GET / HTTP/1.1\r\nHost: localhost\r\n\r\n")
        s.recv(1024)  # the answer has started
        s.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
        s.close()  # reset: the server's write fails
    time.sleep(0.5)
    status, _, body = server.request("GET", "localhost")
    assert status == 200 and len(body) == PAGE_BYTES
    err = server.stop()
    assert err == "", err
