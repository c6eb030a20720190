"""Shared dependencies: the running service, the bearer-token check and field-error replies."""

from __future__ import annotations

import secrets

from fastapi import Header, HTTPException, Request, status

from cabletrack.app.service import Service


def get_service(request: Request) -> Service:
    return request.app.state.service


def require_token(request: Request, authorization: str | None = Header(
        None, description="Bearer <token>, needed when the server has a token")) -> None:
    token = get_service(request).settings.token
    if token is None:
        return
    expected = f"Bearer {token.get_secret_value()}".encode()
    if authorization is None or not secrets.compare_digest(authorization.encode(), expected):
        raise HTTPException(status.HTTP_401_UNAUTHORIZED,
                            "this call changes state: send the header 'Authorization: Bearer <token>'",
                            headers={"WWW-Authenticate": "Bearer"})


def field_errors_response(errors: list[tuple[str, str]], where: str = "body") -> HTTPException:
    """A 422 in FastAPI's own validation format, one entry per bad field."""
    return HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT, [
        {"loc": [where, name], "msg": problem, "type": "value_error"} for name, problem in errors])
