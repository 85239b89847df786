"""Who may watch the page of a cell whose config says ``web: {watch_token: true}``: a request that
holds the cell's token (header ``X-Skillcell-Token``), or the cookie such a request was given (an
``EventSource`` and the 3D loader send no headers of their own). The cookie is a keyed hash of
the token, never the token; ``SameSite=Strict`` and ``HttpOnly`` keep it from other sites and
scripts."""

from __future__ import annotations

import hashlib
import hmac
from http.cookies import CookieError, SimpleCookie
from typing import Any

from skillcell.web.controls import MAX_TOKEN

TOKEN_HEADER = "X-Skillcell-Token"
COOKIE = "skillcell-watch"
MAX_COOKIE = 4096  # characters of a Cookie header read


class WatchGate:
    """Admits every request when ``token`` is ``None`` (watching is open), else only those that
    hold it or its cookie."""

    def __init__(self, token: str | None) -> None:
        self._token = None if token is None else token.encode()
        self._cookie = None if token is None else hmac.new(
            self._token, b"skillcell-watch", hashlib.sha256).hexdigest()

    @property
    def closed(self) -> bool:
        return self._token is not None

    def holds_token(self, headers: Any) -> bool:
        """Whether ``headers`` (a request's) hold the cell's token."""
        token = (headers.get(TOKEN_HEADER) or "")[: MAX_TOKEN + 1].encode(errors="replace")
        return self._token is not None and hmac.compare_digest(token, self._token)

    def admits(self, headers: Any) -> bool:
        """Whether a request with ``headers`` may watch."""
        if self._token is None or self.holds_token(headers):
            return True
        try:
            jar = SimpleCookie((headers.get("Cookie") or "")[:MAX_COOKIE])
        except CookieError:
            return False
        given = jar[COOKIE].value if COOKIE in jar else ""
        return hmac.compare_digest(given.encode(errors="replace"), self._cookie.encode())

    def cookie(self) -> str:
        """The ``Set-Cookie`` value for a request that held the token."""
        return f"{COOKIE}={self._cookie}; Path=/; HttpOnly; SameSite=Strict"
