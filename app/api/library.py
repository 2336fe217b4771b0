"""The protocol library: validated YAML protocols with immutable, numbered revisions (app/store/api_db.py).

A protocol is stored as the YAML text it was given (a run refers to name, revision and the text's
SHA-256). Its name is its URL path segment, so it must match NAME_PATTERN. `load_directory` reads
the YAML files of `protocols/` at start: a file whose text some revision already has adds nothing,
so loading twice, or restarting, changes nothing; a changed file adds a revision; a bad file is
reported and skipped, never fatal.

Revisions are immutable, so each is parsed once: `parsed` keeps the last PARSED_CACHE_SIZE protocols by
(name, revision, SHA-256); listing the library costs a query, not a parse per protocol.
"""

import logging
import re
import threading
from collections import OrderedDict
from pathlib import Path
from typing import NamedTuple

from app.engine.protocols.protocol import Protocol, ProtocolError, parse_protocol
from app.store.api_db import ApiStore, Conflict, RevisionRecord

NAME_PATTERN = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,63}")
"""Allowed protocol names: a letter or digit, then up to 63 letters, digits, '.', '_' or '-'."""
LIBRARY_AUTHOR = "library"
PARSED_CACHE_SIZE = 1024
"""Parsed revisions kept in memory (least recently used dropped first)."""

_log = logging.getLogger("hmcl.api")


class LoadReport(NamedTuple):
    """What `load_directory` did: (name, revision) added, names unchanged, (file, error) rejected."""

    added: list[tuple[str, int]]
    unchanged: list[str]
    rejected: list[tuple[str, str]]


def _name_line(text: str) -> int | None:
    """1-based line of the top-level `name:` key, if any."""
    for number, line in enumerate(text.splitlines(), 1):
        if re.match(r"name\s*:", line):
            return number
    return None


def validate(text: str, source: str = "<request>") -> Protocol:
    """The validated protocol of YAML text; ProtocolError (line, field, message per problem) otherwise."""
    protocol = parse_protocol(text, source)
    if NAME_PATTERN.fullmatch(protocol.name) is None:
        raise ProtocolError(source, [(_name_line(text), "name", f"'{protocol.name}' is not a library name "
                                      "(allowed: 1-64 of A-Z a-z 0-9 . _ -, starting with a letter or digit)")])
    return protocol


class ProtocolLibrary:
    """Protocols and their revisions in the API store."""

    def __init__(self, store: ApiStore) -> None:
        self.store = store
        self._parsed: OrderedDict[tuple[str, int, str], Protocol | None] = OrderedDict()
        self._parsed_lock = threading.Lock()

    def create(self, text: str, *, author: str, source: str = "api") -> tuple[RevisionRecord, Protocol]:
        """Store a new protocol as revision 1; ProtocolError if invalid, Conflict if the name exists."""
        protocol = validate(text)
        record, _ = self.store.add_revision(protocol.name, text, author=author, source=source, create=True)
        self._remember((record.name, record.revision, record.sha256), protocol)
        return record, protocol

    def revise(self, name: str, text: str, *, author: str, source: str = "api") -> tuple[
            RevisionRecord, Protocol, bool]:
        """Store text as protocol `name`'s next revision: (revision, its protocol, True if new; False if the
        text is the latest revision's).

        ProtocolError if invalid or if its `name` field is not `name`; KeyError if there is no such
        protocol; Conflict if it is archived.
        """
        protocol = validate(text)
        if protocol.name != name:
            raise ProtocolError("<request>", [(_name_line(text), "name", f"'{protocol.name}' differs from the "
                                               f"protocol revised, '{name}' (a revision keeps its name)")])
        record, added = self.store.add_revision(name, text, author=author, source=source, create=False)
        self._remember((record.name, record.revision, record.sha256), protocol)
        return record, protocol, added

    def parsed(self, record: RevisionRecord) -> Protocol | None:
        """The protocol of a stored revision, or None if it no longer validates (the schema changed since);
        parsed once per revision (module docstring)."""
        key = (record.name, record.revision, record.sha256)
        with self._parsed_lock:
            if key in self._parsed:
                self._parsed.move_to_end(key)
                return self._parsed[key]
        try:
            protocol = parse_protocol(record.text, f"{record.name}@{record.revision}")
        except ProtocolError as error:
            _log.warning("stored protocol revision no longer validates: %s", error)
            protocol = None
        self._remember(key, protocol)
        return protocol

    def _remember(self, key: tuple[str, int, str], protocol: Protocol | None) -> None:
        with self._parsed_lock:
            self._parsed[key] = protocol
            self._parsed.move_to_end(key)
            while len(self._parsed) > PARSED_CACHE_SIZE:
                self._parsed.popitem(last=False)

    def get(self, name: str, revision: int | None = None) -> tuple[RevisionRecord, Protocol | None]:
        """A stored revision (latest when None) and its protocol (see `parsed`); KeyError if missing."""
        record = self.store.revision(name, revision)
        return record, self.parsed(record)

    def latest(self, *, include_archived: bool = False) -> list[tuple[RevisionRecord, Protocol | None]]:
        """The latest revision of every protocol with its protocol (see `parsed`), by name."""
        return [(r, self.parsed(r)) for r in self.store.latest_revisions(include_archived=include_archived)]

    def revisions(self, name: str) -> list[tuple[RevisionRecord, Protocol | None]]:
        """Every revision of a protocol with its protocol, oldest first (empty if there is no such protocol)."""
        return [(r, self.parsed(r)) for r in self.store.revisions(name)]

    def archive(self, name: str) -> tuple[RevisionRecord, Protocol | None]:
        """Archive a protocol: hidden from the list, no new revisions, every revision still readable."""
        record = self.store.archive(name)
        return record, self.parsed(record)

    def load_directory(self, directory: str | Path) -> LoadReport:
        """Store each *.yaml file of `directory` unless some revision already has its text (module docstring)."""
        report = LoadReport([], [], [])
        for path in sorted(Path(directory).glob("*.yaml")):
            try:
                text = path.read_text(encoding="utf-8")
                protocol = validate(text, str(path))
            except (OSError, UnicodeDecodeError, ProtocolError) as error:
                report.rejected.append((str(path), str(error)))
                _log.warning("protocol library: skipped %s: %s", path, error)
                continue
            if self.store.has_text(protocol.name, text):
                report.unchanged.append(protocol.name)
                continue
            try:
                record, _ = self.store.add_revision(protocol.name, text, author=LIBRARY_AUTHOR, source=str(path),
                                                    create=None)
            except Conflict as error:
                report.rejected.append((str(path), str(error)))
                continue
            report.added.append((record.name, record.revision))
        return report
