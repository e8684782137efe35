"""The web UI at ``/`` and the self-hosted OpenAPI docs at ``/v1/docs``: static files of
the package only (no CDN, works offline).

The pages carry no data and need no auth; everything they show comes from the bearer-token
API, called by the page's script with the token it keeps in ``sessionStorage`` (never in a
URL, so never in an access log). Reports open in a sandboxed frame (opaque origin: their
scripts cannot read the token).
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

from fastapi import APIRouter
from fastapi.responses import HTMLResponse, Response

from cellsvc.errors import NotFound
from cellsvc.viewer import asset

router = APIRouter(include_in_schema=False)



@lru_cache(maxsize=1)
def ui_csp() -> str:
    """The UI's policy. A report opened in the UI is a blob: document, which inherits this
    policy: its one inline script (the viewer bundle of this version) is allowed by hash,
    nothing else inline runs."""
    import base64
    import hashlib

    from cellsvc.viewer import viewer_assets

    h = base64.b64encode(hashlib.sha256(viewer_assets()[0].encode()).digest()).decode()
    return (f"default-src 'self'; script-src 'self' 'sha256-{h}'; "
            "style-src 'self' 'unsafe-inline'; img-src 'self' data: blob:; frame-src blob:; "
            "connect-src 'self'; object-src 'none'; base-uri 'none'; form-action 'none'; "
            "frame-ancestors 'none'")

DOCS_CSP = ("default-src 'self'; script-src 'self'; style-src 'self' 'unsafe-inline'; "
            "img-src 'self' data:; connect-src 'self'; object-src 'none'; base-uri 'none'; "
            "frame-ancestors 'none'")
TYPES = {".js": "text/javascript; charset=utf-8", ".css": "text/css; charset=utf-8",
         ".png": "image/png", ".html": "text/html; charset=utf-8"}
STATIC_HEADERS = {"Cache-Control": "public, max-age=3600", "X-Content-Type-Options": "nosniff"}
UI_FILES = ("ui.js", "ui.css")
DOCS_FILES = ("swagger-ui-bundle.js", "swagger-ui.css", "favicon-32x32.png")


@router.get("/", response_class=HTMLResponse)
def index() -> Response:
    return Response(asset("ui/index.html"), media_type="text/html; charset=utf-8",
                    headers={"Content-Security-Policy": ui_csp(), "X-Frame-Options": "DENY",
                             "Cache-Control": "no-cache", "X-Content-Type-Options": "nosniff",
                             "Referrer-Policy": "no-referrer"})


@router.get("/ui/{name}")
def ui_file(name: str) -> Response:
    if name not in UI_FILES:
        raise NotFound(f"no UI file {name!r}", field="name")
    return Response(asset(f"ui/{name}"), media_type=TYPES[Path(name).suffix],
                    headers=STATIC_HEADERS)


@lru_cache(maxsize=1)
def _swagger_dir() -> Path:
    """The Swagger UI 5 files shipped by the swagger-ui-py package (found without
    importing it: only its static files are used)."""
    import importlib.util

    spec = importlib.util.find_spec("swagger_ui")
    if spec is None or not spec.submodule_search_locations:
        raise NotFound("the swagger-ui-py package is not installed")
    return Path(next(iter(spec.submodule_search_locations))) / "static"


@router.get("/v1/docs", response_class=HTMLResponse)
def docs() -> Response:
    return Response(asset("ui/docs.html"), media_type="text/html; charset=utf-8",
                    headers={"Content-Security-Policy": DOCS_CSP, "Cache-Control": "no-cache",
                             "X-Content-Type-Options": "nosniff"})


@router.get("/v1/docs/static/{name}")
def docs_file(name: str) -> Response:
    if name == "docs-init.js":
        return Response(asset("ui/docs-init.js"), media_type=TYPES[".js"],
                        headers=STATIC_HEADERS)
    if name not in DOCS_FILES:
        raise NotFound(f"no docs file {name!r}", field="name")
    return Response((_swagger_dir() / name).read_bytes(), media_type=TYPES[Path(name).suffix],
                    headers=STATIC_HEADERS)
