"""Who calls: the FastAPI dependency every /v1 route (and /metrics) uses, from the keys in
service/keys.py. A handler takes `who: P` and asks `who.may_see(rec.tenant)`."""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from service.errors import ApiError, responses
from service.keys import KeyRing, Principal, keys_path

bearer = HTTPBearer(auto_error=False, description="An API key from `handsplice keys add TENANT` (needed once the "
                    "keys file holds a key; the legacy `HANDSPLICE_API_TOKEN` works as an admin key).")

V1_ERRORS = responses("unauthorized", "key_revoked", "request_invalid", "redis_unavailable", "auth_unavailable")


def keyring_for(settings) -> KeyRing:
    return KeyRing(keys_path(settings), settings.api_token)


def principal(request: Request, _: Annotated[HTTPAuthorizationCredentials | None, Depends(bearer)]) -> Principal:
    """The caller (from app.state.keyring), or a 401/403/503 problem."""
    who = request.app.state.keyring.identify(request.headers.get("authorization"))
    if isinstance(who, Principal):
        return who
    if who == "revoked":
        raise ApiError(403, "key_revoked", "this API key was revoked; ask for a new one (`handsplice keys add`)")
    if who == "unavailable":
        raise ApiError(503, "auth_unavailable", "the API keys file cannot be read; retry later",
                       headers={"Retry-After": "10"})
    raise ApiError(401, "unauthorized", ("no API key: send Authorization: Bearer KEY" if who == "missing"
                                         else "unknown API key"), headers={"WWW-Authenticate": "Bearer"})


P = Annotated[Principal, Depends(principal)]
