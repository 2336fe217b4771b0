"""The browser dashboard: the static files of web/ (HTML, CSS, vanilla JS, nothing from the network) served at /.

`mount_web(app)` makes the files the app's fallback for HTTP requests that no route matches, so every
route (the API under /api/v1, the live view at /view, and any route added later) keeps precedence over
them; `/` answers web/index.html. WebSocket requests that match no route are refused as before.
"""

from pathlib import Path

from fastapi import FastAPI
from fastapi.staticfiles import StaticFiles

WEB_DIR = Path(__file__).resolve().parent.parent.parent / "web"
"""The dashboard's files (index.html at its root)."""


def mount_web(app: FastAPI, directory: Path = WEB_DIR) -> None:
    """Serve `directory` at / (index.html for a directory) for HTTP paths that no route of `app` takes."""
    files = StaticFiles(directory=directory, html=True)
    unmatched = app.router.default

    async def web_or_unmatched(scope, receive, send) -> None:
        await (files if scope["type"] == "http" else unmatched)(scope, receive, send)

    app.router.default = web_or_unmatched
