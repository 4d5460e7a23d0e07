"""The container's health check (the Dockerfile's HEALTHCHECK): GET /readyz of the server that
this environment's SATTN_* settings describe, on its own port, over TLS when it serves TLS, with
one of its API keys when health needs one. Exit status 0 when the server is ready, 1 if not.

    python -m sattn.service.healthcheck
"""

from __future__ import annotations

import ssl
import sys
import urllib.error
import urllib.request

from sattn.service.auth import load_keys
from sattn.service.settings import Settings

__all__ = ["ready"]

# A server listening on every address is asked on the loopback of the same family.
LOOPBACK = {"0.0.0.0": "127.0.0.1", "": "127.0.0.1", "::": "::1"}


def ready(s: Settings, timeout_s: float = 2.0) -> bool:
    """Whether the server of these settings answers /readyz with 200 within timeout_s."""
    host = LOOPBACK.get(s.host, s.host)
    netloc = f"[{host}]:{s.http_port}" if ":" in host else f"{host}:{s.http_port}"
    headers = {}
    if s.auth_health and (keys := sorted(load_keys(s))):
        headers["X-API-Key"] = keys[0].decode()
    context = None
    if s.tls_cert is not None:  # its own certificate, asked on an address it may not name:
        context = ssl.create_default_context()  # encrypted, not verified (this is the host)
        context.check_hostname = False
        context.verify_mode = ssl.CERT_NONE
    scheme = "https" if context else "http"
    req = urllib.request.Request(f"{scheme}://{netloc}/readyz", headers=headers)
    try:
        with urllib.request.urlopen(req, timeout=timeout_s, context=context) as r:
            return bool(r.status == 200)
    except (urllib.error.URLError, OSError, ValueError):
        return False


def main() -> int:
    from_env: dict[str, object] = {}  # every setting from SATTN_* (or its default)
    return 0 if ready(Settings(**from_env)) else 1  # type: ignore[arg-type]


if __name__ == "__main__":
    sys.exit(main())
