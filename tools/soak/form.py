"""`POST /ground` with a multipart form built by hand, for the soak and memory tools."""

from __future__ import annotations

import urllib.error
import urllib.request


def post(url: str, parts: dict[str, tuple[str, bytes, str]], timeout: float = 60) -> int:
    """The answer's status for a form of `name -> (filename or "", bytes, content type)`; -1 when
    no answer came (connection refused or reset)."""
    boundary = "zsg-tools"
    body = b""
    for name, (filename, data, ctype) in parts.items():
        disposition = f'form-data; name="{name}"' + (f'; filename="{filename}"' if filename else "")
        body += f"--{boundary}\r\nContent-Disposition: {disposition}\r\nContent-Type: {ctype}\r\n\r\n".encode() + data + b"\r\n"
    body += f"--{boundary}--\r\n".encode()
    req = urllib.request.Request(url, body, {"Content-Type": f"multipart/form-data; boundary={boundary}"})
    try:
        with urllib.request.urlopen(req, timeout=timeout) as r:
            r.read()
            return r.status
    except urllib.error.HTTPError as e:
        e.read()
        return e.code
    except OSError:
        return -1
