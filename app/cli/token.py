"""`hmcl token create --role viewer|operator|admin`: store a new API token and print it (shown once)."""

import argparse
from pathlib import Path

from app.cli.errors import CliError
from app.store.api_db import ROLES


def run(args) -> int:
    """Open the data directory's database, create the token, print its text."""
    if args.role not in ROLES:
        raise CliError(f"role '{args.role}' is unknown (allowed: {', '.join(ROLES)})")
    from app.api.context import DATABASE_FILE
    from app.store.api_db import ApiStore

    try:
        store = ApiStore(Path(args.data_dir) / DATABASE_FILE)
    except OSError as error:
        raise CliError(f"cannot open data directory '{args.data_dir}': {error.strerror}") from None
    try:
        token, _ = store.create_token(args.role, label=args.label, created_by="cli")
    finally:
        store.close()
    print(token)
    return 0


def register(subparsers) -> None:
    """Add `token` to the hmcl command parser."""
    parser = subparsers.add_parser("token", help="manage API tokens",
                                   description="Manage the API tokens of a data directory.")
    actions = parser.add_subparsers(dest="action", required=True, metavar="ACTION")
    create = actions.add_parser("create", help="create a token and print it (shown once)",
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    create.add_argument("--role", required=True, help="viewer | operator | admin")
    create.add_argument("--label", default="", help="whose token it is")
    create.add_argument("--data-dir", default="data", help="database and recordings directory")
    create.set_defaults(func=run)
