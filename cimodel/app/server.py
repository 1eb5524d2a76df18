"""The web face of a :class:`~cimodel.app.session.TeachingSession` (FastAPI; the ``[app]`` extra).

Endpoints (JSON in, JSON out; errors are ``{"error": {"code", "message"}}`` with a 4xx/5xx status):

=======================  =====================================================================================
``GET /``                the page; ``GET /static/<name>`` its script and style (read from the package at start)
``GET /api/state``       concepts (names, prototypes with thumbnails), history, WM/LTM sizes, pending proposal
``POST /api/demonstrate`` ``{"stroke": [[u, v, t_ms], ...], "audio_wav_base64": "..."}`` -> first proposal
``POST /api/answer``     ``{"demo": id, "reward": 1 | -1}`` -> next proposal or the committed step
``POST /api/new-concept`` ``{"demo": id}``: none of the proposals; found a new concept
``POST /api/cancel``     ``{"demo": id}``: drop the demonstration
``POST /api/name``       ``{"concept": id, "name": "..."}``
``POST /api/recognise``  like demonstrate, recognition only (the memory is not changed)
``POST /api/save``, ``POST /api/load``  the ``--memory`` file(s), through the learner's own save/load
=======================  =====================================================================================

Hardening: request bodies over :data:`MAX_BODY_BYTES` are refused before they are read in full; POSTs must
be ``application/json`` (so a foreign web page cannot post a "simple" cross-site form to the local app) and
the ``Host`` header must name the bound host or localhost (no DNS rebinding); no request carries a file
path, and the static files are served from an in-memory table, so no client-supplied path reaches the file
system. Pickle is never involved: requests are JSON and the learner files are read by the learners' checked
``torch.load(weights_only=True)`` loader, only from the ``--memory`` path given on the command line.
"""

from __future__ import annotations

import base64
import binascii
from importlib import resources
from typing import Annotated

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, Response
from pydantic import BaseModel, ConfigDict, Field, StrictInt
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.middleware.trustedhost import TrustedHostMiddleware

from cimodel.app.perception import MAX_POINTS, MAX_WAV_BYTES, PerceptionError, speech_sequence, stroke_sequence
from cimodel.app.session import MAX_NAME_LENGTH, SessionError, TeachingSession

__all__ = ["create_app", "MAX_BODY_BYTES"]

_MAX_B64 = 4 * ((MAX_WAV_BYTES + 2) // 3)
#: The largest request body accepted (a full-size WAV in base64 plus a full-size stroke).
MAX_BODY_BYTES = _MAX_B64 + MAX_POINTS * 3 * 24 + 4096

_STATIC_TYPES = {".html": "text/html; charset=utf-8", ".js": "text/javascript; charset=utf-8",
                 ".css": "text/css; charset=utf-8", ".svg": "image/svg+xml"}

#: A stroke coordinate: a JSON number (strict: no numeric strings, no true/false), finite.
FiniteFloat = Annotated[float, Field(strict=True, allow_inf_nan=False)]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


class DemonstrationBody(_Strict):
    """A demonstration: a stroke of pointer samples (u px, v px, t ms) and/or a spoken word as WAV bytes."""

    stroke: list[tuple[FiniteFloat, FiniteFloat, FiniteFloat]] | None = Field(None, max_length=MAX_POINTS)
    audio_wav_base64: str | None = Field(None, max_length=_MAX_B64)


class AnswerBody(_Strict):
    demo: StrictInt
    reward: StrictInt


class DemoBody(_Strict):
    demo: StrictInt


class NameBody(_Strict):
    concept: StrictInt
    name: str = Field(max_length=4 * MAX_NAME_LENGTH)


def _perception(body: DemonstrationBody) -> dict:
    out = {}
    if body.stroke is not None:
        out["visual"] = stroke_sequence(body.stroke)
    if body.audio_wav_base64 is not None:
        try:
            data = base64.b64decode(body.audio_wav_base64, validate=True)
        except (binascii.Error, ValueError):
            raise PerceptionError("audio_wav_base64 is not valid base64") from None
        out["auditory"] = speech_sequence(data)
    if not out:
        raise PerceptionError("a demonstration needs a stroke and/or audio_wav_base64")
    return out


def _error(status: int, code: str, message: str) -> JSONResponse:
    return JSONResponse({"error": {"code": code, "message": message}}, status_code=status)


def _static_files() -> dict[str, tuple[bytes, str]]:
    folder = resources.files("cimodel.app").joinpath("static")
    files = {}
    for entry in folder.iterdir():
        suffix = "." + entry.name.rsplit(".", 1)[-1]
        if entry.is_file() and suffix in _STATIC_TYPES:
            files[entry.name] = (entry.read_bytes(), _STATIC_TYPES[suffix])
    return files


class _BodyLimit:
    """ASGI middleware: refuse bodies over ``limit`` bytes (by Content-Length, and while streaming) with 413,
    and POSTs that are not ``application/json`` with 415."""

    def __init__(self, app, limit: int) -> None:
        self.app, self.limit = app, limit

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        headers = {k.decode("latin-1").lower(): v.decode("latin-1") for k, v in scope.get("headers", [])}
        if scope["method"] == "POST":
            ctype = headers.get("content-type", "").split(";")[0].strip().lower()
            if ctype != "application/json":
                return await _error(415, "unsupported_media_type",
                                    "requests must be JSON (Content-Type: application/json)")(scope, receive, send)
        try:
            declared = int(headers.get("content-length", "0"))
        except ValueError:
            declared = 0
        if declared > self.limit:
            return await _error(413, "too_large", f"request body of {declared} bytes exceeds the limit of "
                                f"{self.limit} bytes")(scope, receive, send)
        # read the whole body first (at most ``limit`` bytes), so an oversized stream never reaches the app
        chunks, seen = [], 0
        while True:
            message = await receive()
            if message["type"] != "http.request":
                return
            chunks.append(message.get("body", b""))
            seen += len(chunks[-1])
            if seen > self.limit:
                return await _error(413, "too_large", f"request body exceeds the limit of {self.limit} bytes")(
                    scope, receive, send)
            if not message.get("more_body", False):
                break
        body = b"".join(chunks)
        delivered = False

        async def replay():
            nonlocal delivered
            if delivered:
                return await receive()
            delivered = True
            return {"type": "http.request", "body": body, "more_body": False}

        await self.app(scope, replay, send)


def create_app(session: TeachingSession, allowed_hosts: list[str] | None = None) -> FastAPI:
    """The FastAPI app serving one session.

    Args:
        session: the teaching session (one learner per app; it serialises updates itself).
        allowed_hosts: ``Host`` header values accepted (default localhost, 127.0.0.1 and ::1; the CLI adds
            the ``--host`` it binds).

    Returns:
        The ASGI app (run it with uvicorn, or test it with ``fastapi.testclient.TestClient``).
    """
    app = FastAPI(title="cimodel teach", docs_url=None, redoc_url=None, openapi_url=None)
    static = _static_files()
    hosts = sorted({"localhost", "127.0.0.1", "[::1]", "testserver", *(allowed_hosts or [])})
    app.add_middleware(TrustedHostMiddleware, allowed_hosts=hosts)
    app.add_middleware(_BodyLimit, limit=MAX_BODY_BYTES)
    app.state.session = session

    @app.exception_handler(SessionError)
    async def _session_error(request: Request, exc: SessionError):
        return _error(exc.status, exc.code, str(exc))

    @app.exception_handler(PerceptionError)
    async def _perception_error(request: Request, exc: PerceptionError):
        return _error(422, "invalid_demonstration", str(exc))

    @app.exception_handler(RequestValidationError)
    async def _validation_error(request: Request, exc: RequestValidationError):
        first = exc.errors()[0] if exc.errors() else {}
        where = ".".join(str(p) for p in first.get("loc", ()) if p != "body")
        return _error(422, "invalid_request", f"{where}: {first.get('msg', 'invalid request')}" if where
                      else str(first.get("msg", "invalid request")))

    @app.exception_handler(StarletteHTTPException)
    async def _http_error(request: Request, exc: StarletteHTTPException):
        return _error(exc.status_code, "http_error", str(exc.detail))

    @app.exception_handler(Exception)
    async def _internal_error(request: Request, exc: Exception):
        return _error(500, "internal_error", f"{type(exc).__name__}: {exc} (the memory is unchanged)")

    @app.get("/")
    def index():
        body, ctype = static["index.html"]
        return Response(body, media_type=ctype)

    @app.get("/static/{name}")
    def asset(name: str):
        if name not in static:
            return _error(404, "not_found", f"no asset {name!r}")
        body, ctype = static[name]
        return Response(body, media_type=ctype)

    @app.get("/api/state")
    def state():
        return session.state()

    @app.post("/api/demonstrate")
    def demonstrate(body: DemonstrationBody):
        return session.demonstrate(_perception(body))

    @app.post("/api/recognise")
    def recognise(body: DemonstrationBody):
        return session.recognise(_perception(body))

    @app.post("/api/answer")
    def answer(body: AnswerBody):
        return session.answer(body.demo, body.reward)

    @app.post("/api/new-concept")
    def new_concept(body: DemoBody):
        return session.found_new_concept(body.demo)

    @app.post("/api/cancel")
    def cancel(body: DemoBody):
        return session.cancel(body.demo)

    @app.post("/api/name")
    def name(body: NameBody):
        return session.name_concept(body.concept, body.name)

    @app.post("/api/save")
    def save():
        return session.save()

    @app.post("/api/load")
    def load():
        return session.load()

    return app
