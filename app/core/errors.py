"""The service's errors: each carries its HTTP status and a machine code; every error the API answers has one
shape, ``ErrorBody``: ``{"detail": "what is wrong", "code": "not_found", "errors": [...]}`` (``errors``: the
fields at fault, where input was invalid)."""

from __future__ import annotations

from typing import Any

from fastapi import Request
from fastapi.responses import JSONResponse
from pydantic import BaseModel, Field


class FieldError(BaseModel):
    loc: list[str | int] = Field(description="where: the part of the request, then the field's path")
    msg: str
    type: str


class ErrorBody(BaseModel):
    """What every error answer holds."""

    detail: str = Field(description="what is wrong, for a person")
    code: str = Field(description="what is wrong, for a program: unauthorized, forbidden, not_found, ...")
    errors: list[FieldError] | None = Field(None, description="the fields at fault, where input was invalid")


class ServiceError(Exception):
    status_code = 400
    code = "bad_request"

    def __init__(self, detail: str, errors: list[dict[str, Any]] | None = None) -> None:
        super().__init__(detail)
        self.detail = detail
        self.errors = errors


class BadInputError(ServiceError):
    status_code = 422
    code = "invalid"


class UnauthorizedError(ServiceError):
    status_code = 401
    code = "unauthorized"


class ForbiddenError(ServiceError):
    status_code = 403
    code = "forbidden"


class NotFoundError(ServiceError):
    status_code = 404
    code = "not_found"


class ConflictError(ServiceError):
    status_code = 409
    code = "conflict"


class TooLargeError(ServiceError):
    status_code = 413
    code = "too_large"


class UnavailableError(ServiceError):
    status_code = 503
    code = "unavailable"


MISSING_KEY = "missing API key: send it as 'Authorization: Bearer <key>' or 'X-API-Key: <key>'"
INVALID_KEY = "invalid or revoked API key"

# the error answers every API route may give, for the OpenAPI document
ERROR_RESPONSES: dict[int | str, dict[str, Any]] = {
    code: {"model": ErrorBody, "description": what}
    for code, what in (
        (400, "the body cannot be parsed (not JSON, or not the form it should be)"),
        (401, "no API key, or one that is unknown or revoked"),
        (403, "the key's role may not do this"),
        (404, "no such resource"),
        (409, "it conflicts with the state: decided already, or the service is not set up for it"),
        (413, "the request body is over the limit"),
        (422, "the input is invalid: what and where in detail and errors"),
        (503, "the database or the scan pipeline is busy; retry after Retry-After seconds"),
    )
}


def field_errors(errors: Any) -> list[dict[str, Any]]:
    """Pydantic's or FastAPI's validation errors as ``FieldError`` dicts (their inputs left out: a scan's
    metadata may be large, and is the caller's own)."""
    return [
        {
            "loc": [p if isinstance(p, int) else str(p) for p in e.get("loc", ())],
            "msg": e["msg"],
            "type": e["type"],
        }
        for e in errors
    ]


def errors_text(errors: list[dict[str, Any]]) -> str:
    """``FieldError`` dicts for a person: ``where.it.is: what is wrong; ...``."""
    return "; ".join(f"{'.'.join(str(p) for p in e['loc'])}: {e['msg']}" for e in errors)


def error_response(
    status: int,
    detail: str,
    code: str,
    errors: list[dict[str, Any]] | None = None,
    headers: dict[str, str] | None = None,
) -> JSONResponse:
    body: dict[str, Any] = {"detail": detail, "code": code}
    if errors is not None:
        body["errors"] = errors
    return JSONResponse(body, status_code=status, headers=headers)


# the machine code of each status, as the errors above name them (for the framework's own HTTP errors)
_ERRORS: list[type[ServiceError]] = [ServiceError, *ServiceError.__subclasses__()]
HTTP_CODES = {c.status_code: c.code for c in _ERRORS} | {405: "method"}


async def service_error_handler(_request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, ServiceError)
    headers = {"WWW-Authenticate": "Bearer"} if isinstance(exc, UnauthorizedError) else None
    if isinstance(exc, UnavailableError):
        headers = {"Retry-After": "1"}
    return error_response(exc.status_code, exc.detail, exc.code, exc.errors, headers)
