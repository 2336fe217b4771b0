"""`hmcl serve`: the REST API (app/api) under uvicorn, one worker, with the embedded default store.

The data directory (default ./data) holds the SQLite database and the recordings; the run manager
(app/runtime/manager.py) starts runs there with the chosen driver; the protocol library (default
./protocols) is loaded at start. Stopping the server aborts a run still active and closes the store. On the first start without any token an admin
token is created and printed once (or HMCL_ADMIN_TOKEN is stored as one).
"""

import argparse
import logging
import re
from pathlib import Path

from app.cli.errors import CliError
from app.drivers.base import UDP_SCHEME, parse_address
from app.engine.limits import Range

PORTS = Range(1, 65535)


SHIPPED_PROTOCOLS = Path(__file__).resolve().parents[2] / "protocols"
"""The protocol library of the source tree (the thesis's experiments)."""

TOKEN_IN_QUERY = re.compile(r"([?&]token=)[^&\s]*")
"""A token in a query string: the live view's iframe and the event stream pass it there (no header possible)."""


class RedactTokens(logging.Filter):
    """Access-log lines show a token given in a query string as ***: a log must not hold credentials."""

    def filter(self, record: logging.LogRecord) -> bool:
        if isinstance(record.args, tuple):
            record.args = tuple(TOKEN_IN_QUERY.sub(r"\1***", arg) if isinstance(arg, str) else arg
                                for arg in record.args)
        return True


def check_driver(spec: str) -> str:
    """spec if it names a driver (sim or udp://HOST:PORT); CliError naming it otherwise."""
    if spec == "sim":
        return spec
    if spec.startswith(UDP_SCHEME):
        try:
            parse_address(spec[len(UDP_SCHEME):])
        except ValueError as error:
            raise CliError(str(error)) from None
        return spec
    raise CliError(f"driver '{spec}' is unknown (allowed: sim, udp://HOST:PORT)")


def run(args) -> int:
    """Validate, open the data directory, print a first admin token if one was made, serve until stopped."""
    if not PORTS.contains(args.port):
        raise CliError(f"port {args.port} is outside the allowed range {PORTS.low}-{PORTS.high}")
    driver = check_driver(args.driver)
    protocols = Path(args.protocols_dir)
    if not protocols.is_dir():
        raise CliError(f"protocols directory '{protocols}' does not exist (allowed: an existing directory)")
    import pyarrow as pa
    import uvicorn

    from app.api.app import create_app
    from app.api.auth import ensure_admin_token
    from app.api.context import AppContext
    from app.runtime.manager import RunManager

    # Arrow on the system allocator here: pyarrow's default, mimalloc, keeps a heap per thread, and the server's
    # worker threads each kept tens of MB of an export's buffers (benchmarks/api_load.py, 300 MB budget).
    pa.set_memory_pool(pa.system_memory_pool())
    try:
        manager = RunManager(args.data_dir, driver=driver)
        context = AppContext.open(args.data_dir, driver=driver, protocols_dir=protocols, run_manager=manager)
    except OSError as error:
        raise CliError(f"cannot open data directory '{args.data_dir}': {error.strerror}") from None
    try:
        try:
            token = ensure_admin_token(context.api)
        except ValueError as error:
            raise CliError(str(error)) from None
        if token is not None:
            print(f"hmcl: first start: admin token (shown once, store it now): {token}", flush=True)
        for path, problem in context.library_report.rejected:
            print(f"hmcl: protocol file skipped: {problem}", flush=True)
        logging.getLogger("uvicorn.access").addFilter(RedactTokens())
        uvicorn.run(create_app(context, live_view=True), host=args.host, port=args.port, workers=1, log_level=args.log_level)
    finally:
        context.close()
    return 0


def register(subparsers) -> None:
    """Add `serve` to the hmcl command parser."""
    parser = subparsers.add_parser(
        "serve", help="run the REST API server", formatter_class=argparse.ArgumentDefaultsHelpFormatter,
        description="Serve the hmcl REST API (/api/v1, OpenAPI at /api/v1/docs) with uvicorn, one worker.")
    parser.add_argument("--host", default="127.0.0.1", help="address to listen on")
    parser.add_argument("--port", type=int, default=8000, help="TCP port (1-65535)")
    parser.add_argument("--driver", default="sim", help="rig driver: sim | udp://HOST:PORT")
    parser.add_argument("--data-dir", default="data", help="database and recordings directory")
    parser.add_argument("--protocols-dir", default=str(SHIPPED_PROTOCOLS),
                        help="protocol library loaded at start (default: the protocols/ shipped with hmcl)")
    parser.add_argument("--log-level", default="info", choices=("critical", "error", "warning", "info", "debug"),
                        help="uvicorn log level")
    parser.set_defaults(func=run)
