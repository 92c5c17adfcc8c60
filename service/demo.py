"""The browser demo page: `add_demo_routes(app, settings)` serves one static page at GET / that posts a
frame (a file or the browser's camera) to /predict and draws the answer: 3D boxes, axes, a pose table.

Plain HTML, CSS and one JavaScript module from `service/static/`; no build step and nothing fetched from
another origin (the page's Content-Security-Policy allows its own origin only). The page talks to the public
API like any client (`/predict`, `/v1/model`, X-API-Key), so these routes add no behaviour to it and stay out
of the contract (`include_in_schema=False`). Off with TINYPOSE_DEMO_PAGE=false or `tinypose serve
--no-demo-page`.

Routes: GET / (the page), GET /demo/demo.js and /demo/demo.css, and the README's sample frame as a one-click
example: GET /demo/sample.jpg and GET /demo/sample.json (its K and size), 404 where examples/ is not shipped
(a wheel install).
"""

from __future__ import annotations

import json
from pathlib import Path

from fastapi import FastAPI
from fastapi.responses import FileResponse, JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException

from service.settings import ServiceSettings

STATIC_DIR = Path(__file__).resolve().with_name("static")
SAMPLE_IMAGE = Path(__file__).resolve().parents[1] / "examples" / "sample_frame.jpg"
SAMPLE_TRUTH = SAMPLE_IMAGE.with_suffix(".json")

# The page's own files, by the name it asks for (a fixed table: no path from the request reaches the disk).
ASSETS = {
    "demo.js": "text/javascript; charset=utf-8",
    "demo.css": "text/css; charset=utf-8",
}
# Same origin only: no third-party script, style or connection; images and video from local blobs.
PAGE_POLICY = (
    "default-src 'none'; script-src 'self'; style-src 'self'; connect-src 'self'; "
    "img-src 'self' blob: data:; media-src 'self' blob:; base-uri 'none'; form-action 'none'; "
    "frame-ancestors 'none'"
)
HEADERS = {
    "Cache-Control": "no-cache",
    "X-Content-Type-Options": "nosniff",
    "Referrer-Policy": "no-referrer",
}


def add_demo_routes(app: FastAPI, settings: ServiceSettings) -> None:
    """Add the page and its files to `app`, unless `settings.demo_page` is off."""
    if not settings.demo_page:
        return

    @app.get("/", include_in_schema=False)
    async def demo_page() -> FileResponse:
        headers = {**HEADERS, "Content-Security-Policy": PAGE_POLICY}
        return FileResponse(STATIC_DIR / "index.html", media_type="text/html; charset=utf-8", headers=headers)

    @app.get("/demo/sample.jpg", include_in_schema=False)
    async def demo_sample_image() -> FileResponse:
        if not SAMPLE_IMAGE.is_file():
            raise StarletteHTTPException(404, "no sample frame in this installation")
        return FileResponse(SAMPLE_IMAGE, media_type="image/jpeg", headers=HEADERS)

    @app.get("/demo/sample.json", include_in_schema=False)
    async def demo_sample_camera() -> JSONResponse:
        return JSONResponse(sample_camera(), headers=HEADERS)

    @app.get("/demo/{name}", include_in_schema=False)
    async def demo_asset(name: str) -> FileResponse:
        media_type = ASSETS.get(name)
        if media_type is None:
            raise StarletteHTTPException(404, f"no demo file {name[:64]!r}")
        return FileResponse(STATIC_DIR / name, media_type=media_type, headers=HEADERS)


def sample_camera() -> dict:
    """The sample frame's intrinsics and size, from its ground-truth file (404 when it is not shipped)."""
    if not (SAMPLE_IMAGE.is_file() and SAMPLE_TRUTH.is_file()):
        raise StarletteHTTPException(404, "no sample frame in this installation")
    truth = json.loads(SAMPLE_TRUTH.read_text(encoding="utf-8"))
    K = truth["K"]
    return {
        "fx": K[0][0],
        "fy": K[1][1],
        "cx": K[0][2],
        "cy": K[1][2],
        "width": truth.get("width"),
        "height": truth.get("height"),
        "image": "demo/sample.jpg",
    }
