"""Tokens and the audit log: who am I (any role); list, create and revoke tokens, read the audit log (admin)."""

from fastapi import APIRouter, Path, Query, Request, Response
from starlette.concurrency import run_in_threadpool

from app.api.auth import Admin, Viewer
from app.api.models import AuditOut, TokenCreate, TokenCreated, TokenOut, Whoami
from app.api.problems import ApiProblem, responses

router = APIRouter(tags=["auth"])


@router.get("/auth/whoami", summary="The caller's token id, role and label", responses=responses(401))
async def whoami(principal: Viewer) -> Whoami:
    return Whoami(token_id=principal.token_id, role=principal.role, label=principal.label)


@router.get("/tokens", summary="Every token (never their text)", responses=responses(401, 403))
async def list_tokens(request: Request, _: Admin) -> list[TokenOut]:
    tokens = await run_in_threadpool(request.app.state.context.api.tokens)
    return [TokenOut(**vars(t)) for t in tokens]


@router.post("/tokens", status_code=201, summary="Create a token (its text is returned this once)",
             responses=responses(401, 403, 413, 422))
async def create_token(request: Request, response: Response, body: TokenCreate, principal: Admin) -> TokenCreated:
    api = request.app.state.context.api
    token, info = await run_in_threadpool(lambda: api.create_token(body.role, label=body.label,
                                                                   created_by=principal.author))
    response.headers["Location"] = f"/api/v1/tokens/{info.id}"
    return TokenCreated(**vars(info), token=token)


@router.delete("/tokens/{token_id}", summary="Revoke a token", responses=responses(401, 403, 422,
                                                                                     s404="No such token"))
async def revoke_token(request: Request, _: Admin, token_id: int = Path(ge=1, le=2**63 - 1)) -> TokenOut:
    api = request.app.state.context.api
    try:
        info = await run_in_threadpool(api.revoke_token, token_id)
    except KeyError:
        raise ApiProblem(404, "not-found", "Not Found", f"no token {token_id}") from None
    return TokenOut(**vars(info))


@router.get("/audit", summary="The audit log of write requests, newest first", responses=responses(401, 403, 422))
async def audit_log(request: Request, _: Admin, limit: int = Query(100, ge=1, le=1000),
                    before_id: int | None = Query(None, ge=1, le=2**63 - 1, description="only entries older than this id")
                    ) -> list[AuditOut]:
    context = request.app.state.context
    await run_in_threadpool(context.audit.flush)  # the log as of this request
    entries = await run_in_threadpool(lambda: context.api.audit_log(limit=limit, before_id=before_id))
    return [AuditOut(**vars(e)) for e in entries]
