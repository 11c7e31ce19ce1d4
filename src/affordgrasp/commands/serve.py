"""``affordgrasp serve``: the HTTP API (extra [serve])."""

from __future__ import annotations

from ..errors import require

HELP = "serve the planner over HTTP (POST /v1/plan, GET /healthz)"


def add_arguments(p) -> None:
    p.add_argument("--host", default="127.0.0.1", help="address to listen on")
    p.add_argument("--port", type=int, default=8000, help="TCP port")
    p.add_argument("--reasoner", default="knowledge", help="default reasoner backend")


def run(args) -> int:
    uvicorn = require("uvicorn", "serve")
    from ..service import create_app

    uvicorn.run(create_app(default_reasoner=args.reasoner), host=args.host, port=args.port, log_level="info")
    return 0
