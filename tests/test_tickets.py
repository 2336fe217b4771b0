"""One ticket store for every use (app/api/tickets.py): lifetime, single use, one per token, a bound, on a fake
clock. Its users' own rules are tested through their routes (test_api_view.py, test_api_downloads.py)."""

from app.api.tickets import TicketPolicy, Tickets


def _store(policy: TicketPolicy):
    now = [100.0]
    return Tickets(policy, clock=lambda: now[0]), now


def test_a_ticket_is_good_for_its_lifetime_only_and_expired_ones_are_forgotten():
    tickets, now = _store(TicketPolicy(lifetime_s=300, single_use=False, one_per_token=False, max_live=10))
    first = tickets.issue("token-a")
    now[0] += 299.9
    assert tickets.redeem(first) == "token-a" and tickets.redeem(first) == "token-a"  # many uses
    now[0] += 0.2
    assert tickets.redeem(first) is None
    second = tickets.issue("token-b")  # forgets the expired one
    assert tickets.redeem(second) == "token-b" and first not in tickets._tickets


def test_a_single_use_ticket_is_used_up():
    tickets, _ = _store(TicketPolicy(lifetime_s=30, single_use=True, one_per_token=False, max_live=10))
    ticket = tickets.issue("token-a")
    assert tickets.redeem(ticket) == "token-a"
    assert tickets.redeem(ticket) is None
    assert tickets.redeem(None) is None and tickets.redeem("made-up") is None


def test_one_per_token_replaces_the_last_and_the_bound_forgets_the_oldest():
    tickets, _ = _store(TicketPolicy(lifetime_s=None, single_use=False, one_per_token=True, max_live=3))
    a1 = tickets.issue("a")
    a2 = tickets.issue("a")
    assert tickets.redeem(a1) is None and tickets.redeem(a2) == "a"
    b, c, d = (tickets.issue(t) for t in "bcd")  # a2 is the oldest of four: forgotten
    assert tickets.redeem(a2) is None and [tickets.redeem(t) for t in (b, c, d)] == ["b", "c", "d"]
    assert len(tickets._tickets) == 3 and "a" not in tickets._by_token

