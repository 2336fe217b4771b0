"""Tickets: random strings standing for an API token where a browser cannot send its header, in memory only.

A page load (the live view's iframe), a WebSocket of that page, or a download link cannot carry
`Authorization: Bearer`, and a token in a URL would stay in logs and histories. So the dashboard,
signed in with its token, is handed a ticket instead, and `Tickets` keeps ticket -> token under one
`TicketPolicy` per use (declared beside the use: app/view/proxy.py, app/api/routes/downloads.py):

- `lifetime_s`: how long a ticket is good after it is issued (None: until forgotten);
- `single_use`: redeeming a ticket uses it up;
- `one_per_token`: a new ticket of a token replaces its last;
- `max_live`: tickets kept at most, the oldest forgotten first.

A ticket stands for its token, never for a role: whoever redeems one authenticates that token as a
header would (`require_role`), so a revoked token's tickets are refused at their next use, and a
stream opened with one re-checks the token every REVALIDATE_S (app/api/auth.py). A server restart
forgets every ticket. Used from the event loop only (no lock).
"""

import secrets
import time
from collections import OrderedDict
from dataclasses import dataclass


@dataclass(frozen=True)
class TicketPolicy:
    """How the tickets of one use live (module docstring)."""

    lifetime_s: float | None
    single_use: bool
    one_per_token: bool
    max_live: int


class Tickets:
    """ticket -> (token, expiry on the monotonic clock) under a TicketPolicy."""

    def __init__(self, policy: TicketPolicy, clock=time.monotonic) -> None:
        self.policy, self._clock = policy, clock
        self._tickets: OrderedDict[str, tuple[str, float]] = OrderedDict()
        self._by_token: dict[str, str] = {}

    def issue(self, token: str) -> str:
        """A new ticket standing for token (256 random bits, URL-safe)."""
        now = self._clock()
        if self.policy.one_per_token:
            self._forget(self._by_token.get(token))
        while self._tickets and (len(self._tickets) >= self.policy.max_live
                                 or next(iter(self._tickets.values()))[1] <= now):
            self._forget(next(iter(self._tickets)))  # issued in order of expiry: the oldest first
        ticket = secrets.token_urlsafe(32)
        lifetime = self.policy.lifetime_s
        self._tickets[ticket] = (token, now + lifetime if lifetime is not None else float("inf"))
        if self.policy.one_per_token:
            self._by_token[token] = ticket
        return ticket

    def redeem(self, ticket: str | None) -> str | None:
        """The token an unexpired ticket stands for (a single-use ticket is used up), else None."""
        token, expiry = self._tickets.get(ticket, (None, 0.0)) if ticket else (None, 0.0)
        if token is None or expiry <= self._clock():
            return None
        if self.policy.single_use:
            self._forget(ticket)
        return token

    def _forget(self, ticket: str | None) -> None:
        token, _ = self._tickets.pop(ticket, (None, 0.0)) if ticket else (None, 0.0)
        if token is not None and self._by_token.get(token) == ticket:
            del self._by_token[token]
