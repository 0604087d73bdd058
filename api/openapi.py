"""The service's OpenAPI document: FastAPI's, plus what it cannot infer from routes that parse their own bodies.

Those routes accept JSON or msgpack-numpy, so their request bodies are declared here (``body_doc``) and their
schemas added to the components; the two API-key schemes are the global requirement, and the public routes say
they need none (and drop the error replies only a keyed route gives).
"""

from __future__ import annotations

from fastapi import FastAPI
from fastapi.openapi.utils import get_openapi
from pydantic import BaseModel
from pydantic.json_schema import models_json_schema

from api import schemas as S
from api.auth import PUBLIC_PATHS, PUBLIC_PREFIXES
from api.bodies import MSGPACK

__all__ = ["body_doc", "service_openapi"]

# The bodies that routes parse themselves (JSON or msgpack), whose schemas FastAPI does not see.
PARSED_BODIES: list[type[BaseModel]] = [S.RolloutRequest, S.SessionCreate, S.StepRequest, S.CloseRequest]


def body_doc(model: type[BaseModel]) -> dict:
    """``openapi_extra`` for a route that parses ``model`` from JSON or msgpack."""
    ref = {"$ref": f"#/components/schemas/{model.__name__}"}
    return {
        "requestBody": {"required": True, "content": {"application/json": {"schema": ref}, MSGPACK: {"schema": ref}}}
    }


def service_openapi(app: FastAPI) -> dict:
    """The document ``/openapi.json`` serves, built once per app."""
    if app.openapi_schema:
        return app.openapi_schema
    schema = get_openapi(title=app.title, version=app.version, description=app.description, routes=app.routes)
    _, defs = models_json_schema(
        [(m, "validation") for m in PARSED_BODIES], ref_template="#/components/schemas/{model}"
    )
    schema.setdefault("components", {}).setdefault("schemas", {}).update(defs.get("$defs", {}))
    # Every route needs a key (either header) but the public ones, which say so with an empty requirement.
    schema["components"]["securitySchemes"] = {
        "ApiKeyHeader": {"type": "apiKey", "in": "header", "name": "X-API-Key"},
        "Bearer": {"type": "http", "scheme": "bearer", "description": "Authorization: Bearer <key>"},
    }
    schema["security"] = [{"ApiKeyHeader": []}, {"Bearer": []}]
    for path, ops in schema.get("paths", {}).items():
        public = path in PUBLIC_PATHS or path.startswith(PUBLIC_PREFIXES)
        for op in ops.values():
            if public:
                op["security"] = []
                for code in ("400", "401", "410", "413", "415", "429"):
                    op.get("responses", {}).pop(code, None)
    app.openapi_schema = schema
    return schema
