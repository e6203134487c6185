"""A local HTTP server for a result folder (`tmnet view --serve`): 127.0.0.1 only, the folder read-only."""

from __future__ import annotations

import functools
import http.server
from pathlib import Path

from tmnet_jax.errors import TmnetError


class _Handler(http.server.SimpleHTTPRequestHandler):
    """The standard file handler (one log line per request on stderr) with the GLB media type."""

    extensions_map = {**http.server.SimpleHTTPRequestHandler.extensions_map, ".glb": "model/gltf-binary"}


def make_server(folder: str | Path, port: int) -> http.server.ThreadingHTTPServer:
    """A threading HTTP server for FOLDER on 127.0.0.1:PORT (0: a free port; see `server.server_address`);
    TmnetError when the port cannot be bound."""
    handler = functools.partial(_Handler, directory=str(Path(folder).resolve()))
    try:
        return http.server.ThreadingHTTPServer(("127.0.0.1", port), handler)
    except OSError as exc:
        raise TmnetError(f"127.0.0.1:{port}: cannot serve there ({exc.strerror or exc}); pick another --port") from None


def serve_folder(folder: str | Path, port: int, page: str = "index.html") -> None:
    """Serve FOLDER on 127.0.0.1:PORT until interrupted (Ctrl-C ends it quietly), printing the page's URL."""
    server = make_server(folder, port)
    host, bound = server.server_address[:2]
    print(f"serving {folder} on http://{host}:{bound}/{page} (Ctrl-C stops)", flush=True)
    try:
        server.serve_forever()
    except KeyboardInterrupt:  # Ctrl-C: the way to stop it, not an error
        print("stopped", flush=True)
    finally:
        server.server_close()
