"""HTTP API for a robot stack (extra ``[serve]``).

    POST /v1/plan   multipart form: rgb (image file), depth (.npy metres or 16-bit PNG), camera (camera.json),
                    instruction (text); optional: objects (comma-separated), depth_scale, mask / object_mask /
                    part_mask (image files), method, reasoner, grounder, grasp, selector.
                    -> 200 the grasp.json document; 4xx {"error": "..."} for bad input or no grasp.
    GET  /healthz   -> {"status": "ok", "version": ...}
"""

# No ``from __future__ import annotations`` here: FastAPI resolves the endpoint's annotations at
# runtime, and UploadFile is imported inside create_app (lazily, as an extra).
import tempfile
import threading
from pathlib import Path

from .errors import AffordGraspError, InputError, require

_LOCK = threading.Lock()


def create_app(default_reasoner: str = "knowledge"):
    require("fastapi", "serve")
    require("multipart", "serve", "python-multipart")
    from fastapi import FastAPI, File, Form, UploadFile
    from fastapi.responses import JSONResponse

    from . import __version__
    from .io import load_observation, read_mask
    from .pipeline import Pipeline, PipelineConfig

    app = FastAPI(title="affordgrasp", version=__version__,
                  description="Task-oriented grasp planning: instruction + RGB-D -> 6-DoF grasp "
                              "(camera frame: OpenCV; gripper: +z approach, +x closing).")
    pipelines: dict[tuple, Pipeline] = {}

    from fastapi.exceptions import RequestValidationError

    @app.exception_handler(RequestValidationError)
    def _bad_form(request, exc: RequestValidationError):
        # a missing or mistyped form field: the same {"error": ...} shape as every other bad input
        errs = exc.errors()
        first = errs[0] if errs else {}
        where = ".".join(str(x) for x in first.get("loc", ()) if x != "body") or "request"
        return JSONResponse(status_code=422, content={"error": f"{where}: {first.get('msg', 'invalid')}"})

    @app.get("/healthz")
    def healthz():
        return {"status": "ok", "version": __version__}

    @app.post("/v1/plan")
    def plan(rgb: UploadFile = File(...), depth: UploadFile = File(...), camera: UploadFile = File(...),
             instruction: str = Form(...), objects: str | None = Form(None), depth_scale: float = Form(1000.0),
             mask: UploadFile | None = File(None), object_mask: UploadFile | None = File(None),
             part_mask: UploadFile | None = File(None), method: str = Form("ours"),
             reasoner: str = Form(default_reasoner), grounder: str | None = Form(None),
             grasp: str = Form("antipodal"), selector: str | None = Form(None)):
        try:
            with tempfile.TemporaryDirectory() as tmp:
                tmp = Path(tmp)

                def save(up: UploadFile, name: str) -> Path:
                    data = up.file.read()
                    suffix = Path(up.filename or "").suffix.lower()
                    if not suffix:  # no file name: recognise a .npy array by its magic bytes
                        suffix = ".npy" if data[:6] == b"\x93NUMPY" else ".bin"
                    p = tmp / f"{name}{suffix}"
                    p.write_bytes(data)
                    return p

                obs = load_observation(save(rgb, "rgb"), save(depth, "depth"), save(camera, "camera"),
                                       depth_scale)
                ctx = {}
                if mask is not None:
                    m = read_mask(save(mask, "mask"), obs.depth_m.shape, "mask")
                    ctx = {"object_mask": m, "part_mask": m}
                else:
                    if object_mask is not None:
                        ctx["object_mask"] = read_mask(save(object_mask, "object_mask"), obs.depth_m.shape,
                                                       "object_mask")
                    if part_mask is not None:
                        ctx["part_mask"] = read_mask(save(part_mask, "part_mask"), obs.depth_m.shape, "part_mask")
                        ctx.setdefault("object_mask", ctx["part_mask"])
                    elif "object_mask" in ctx:
                        ctx["part_mask"] = ctx["object_mask"]
                g = grounder or ("mask" if ctx else "transformers")
                if g == "oracle":
                    raise InputError("the oracle grounder works only inside the simulator")
                if g == "mask" and not ctx:
                    raise InputError("the mask grounder needs a mask, or object_mask / part_mask")
                key = (method, reasoner, g, grasp, selector)
                with _LOCK:
                    if key not in pipelines:
                        pipelines[key] = Pipeline(PipelineConfig.for_method(
                            method, reasoner=reasoner, grounder=g, grasp=grasp, selector=selector))
                    pipe = pipelines[key]
                    cands = [s.strip() for s in objects.split(",") if s.strip()] if objects else None
                    result = pipe.plan(obs, instruction, cands, grounding_context=ctx)
            doc = result.to_json()
            if not result.ok:
                return JSONResponse(status_code=422, content={"error": result.message, **doc})
            return doc
        except AffordGraspError as e:
            return JSONResponse(status_code=400, content={"error": str(e).splitlines()[0] if str(e) else "bad input"})

    return app
