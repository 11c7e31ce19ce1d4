"""Marks grounder: class-agnostic tabletop segments, numbered on the image, and a vision-language model
that says which mark is the object and which the part ("set-of-mark" prompting, as open-world
grasping systems such as OWG ground). No detector and no segmentation weights.

1. :func:`affordgrasp.segmentation.tabletop.segment_tabletop` gives the instances on the table and
   the part proposals of each (from geometry alone).
2. The instances are drawn as numbered marks on the image; the VLM is asked which mark is
   ``affordance.object`` (the reply's ``mark`` is constrained by a JSON-schema enum of the marks shown).
3. The chosen instance's part proposals are drawn as numbered tiles (each tile the object's crop with
   one proposal highlighted); the VLM is asked which tile shows ``affordance.part``.

The VLM is reached over the same OpenAI-compatible endpoint and with the same options as the
``openai`` reasoner (base URL, model, key, timeout, retries, response-format fallback); its worked
examples are data (``data/marks_examples.json`` or a file of the user's). Every reply, valid or not,
and every mark shown are kept in the grounding's ``info`` (the plan's record).

``mode="box"`` (:mod:`affordgrasp.grounding.marks_box`, for VLMs that localise natively): the VLM
answers a box and optional points instead of a mark, on the plain image, then on the chosen
instance's crop; the masks are the instance and the part proposal they select.

The picker ``oracle`` is a test double for the benchmark, never for real use: it chooses the mark
with the best IoU with the simulator's masks (the grounding context of the ``oracle`` grounder),
which measures the ceiling of this grounder; every label and record it makes says "oracle".
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass, fields
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ConfigError, GroundingError, InputError, PartGroundingError
from ..labels import normalise_label
from ..reasoning.openai_vlm import OpenAIReasonerConfig
from ..registry import configure
from ..types import Affordance, Grounding, Observation

SCHEMA_NAME = "mark_choice"
PICKERS = ("vlm", "oracle")
MODES = ("marks", "box")

SYSTEM_PROMPT = """You are the visual grounding module of a robot that grasps household objects.
You receive an image on which numbered marks are drawn, and a question about it.
{step_rule}
Answer with one JSON object only, no other text:
{{"mark": <one of the numbers shown>, "reasoning": "<one sentence>"}}."""

OBJECT_RULE = ("Each mark outlines one object standing on the table; its number is written on it in a box. "
               "Say which mark is the object asked for.")
PART_RULE = ("The image is a grid of numbered tiles; every tile shows the same object with one candidate region "
             "highlighted in colour and the rest darkened; the tile's number is in its top-left corner. "
             "Say which tile highlights the part asked for.")


class _BadReply(Exception):
    """A reply that does not name one of the marks shown (retried)."""


def mark_schema(marks: Sequence[int]) -> dict[str, Any]:
    """JSON schema of a reply: ``mark`` one of ``marks`` (an enum), ``reasoning`` a string."""
    return {"type": "object",
            "properties": {"mark": {"type": "integer", "enum": [int(m) for m in marks]},
                           "reasoning": {"type": "string"}},
            "required": ["mark", "reasoning"], "additionalProperties": False}


def response_format(marks: Sequence[int], mode: str = "json_schema") -> dict[str, Any]:
    schema = mark_schema(marks)
    if mode == "json_schema":
        return {"type": "json_schema", "json_schema": {"name": SCHEMA_NAME, "strict": True, "schema": schema}}
    if mode == "json_object":
        return {"type": "json_object", "schema": schema}
    raise ValueError(f"unknown response format mode {mode!r}")


def parse_mark_reply(content: Any, marks: Sequence[int]) -> tuple[int, str]:
    """(mark, reasoning) of a reply's text; ``_BadReply`` (one line) unless it names a mark shown."""
    from ..reasoning.replies import reply_object

    obj = reply_object(content, _BadReply)
    m = obj.get("mark")
    if isinstance(m, str) and m.strip().isdigit():
        m = int(m.strip())
    if isinstance(m, float) and m.is_integer():
        m = int(m)
    if not isinstance(m, int) or isinstance(m, bool):
        raise _BadReply(f"the reply's 'mark' is not a number: {m!r}")
    if m not in set(int(k) for k in marks):
        raise _BadReply(f"the reply chose mark {m}, which is not among the marks shown "
                        f"({', '.join(str(k) for k in marks)})")
    why = obj.get("reasoning")
    return m, why.strip() if isinstance(why, str) else ""


# --------------------------------------------------------------------------
# worked examples (data)
# --------------------------------------------------------------------------

@dataclass(frozen=True)
class MarkExample:
    step: str               # "object" or "part"
    object: str
    part: str
    task: str
    marks: tuple[int, ...]
    scene: str              # a description of the marked image, in words
    answer: dict[str, Any]  # {"mark": k, "reasoning": ...}


def default_examples_path() -> Path:
    return Path(str(resources.files("affordgrasp") / "data" / "marks_examples.json"))


def load_mark_examples(path: str | Path | None = None) -> list[MarkExample]:
    """The worked examples of a JSON file (the shipped ones when ``path`` is None); InputError (one
    line, naming the example) when one is malformed or its answer's mark is not among its marks."""
    from .marks_box import read_examples

    p = Path(path) if path else default_examples_path()
    out = []
    for k, e in read_examples(p, "marks examples"):
        marks = e.get("marks")
        if not isinstance(marks, list) or not marks or not all(isinstance(m, int) for m in marks):
            raise InputError(f"{p}: example {k}: 'marks' must be a non-empty list of integers")
        try:
            parse_mark_reply(json.dumps(e.get("answer")), marks)
        except _BadReply as err:
            raise InputError(f"{p}: example {k}: its answer does not pass the reply parser: {err}") from None
        out.append(MarkExample(e["step"], e["object"].strip(), e["part"].strip(), e["task"].strip(),
                               tuple(marks), e["scene"].strip(), dict(e["answer"])))
    return out


def question_text(step: str, affordance: Affordance, marks: Sequence[int]) -> str:
    what = (f"Which mark is the {affordance.object}?" if step == "object" else
            f"Which tile highlights the {affordance.part} of the {affordance.object}?")
    task = f"Task: {affordance.task}. " if affordance.task else ""
    return (f"{task}The robot will grasp the {affordance.object} by its {affordance.part}. {what} "
            f"Marks shown: {', '.join(str(m) for m in marks)}.")


def example_messages(examples: Sequence[MarkExample], step: str) -> list[dict[str, Any]]:
    from .marks_box import example_turns

    return example_turns(examples, step, lambda aff, e: question_text(step, aff, e.marks))


# --------------------------------------------------------------------------
# images
# --------------------------------------------------------------------------

def object_image(rgb: np.ndarray, instances: Sequence[tuple[int, np.ndarray]]) -> np.ndarray:
    from ..segmentation.draw import draw_marks

    return np.asarray(draw_marks(rgb, instances))


def with_attached(object_mask: np.ndarray, proposals: Sequence[Any]) -> np.ndarray:
    """The object's mask and its ``attached`` proposals (neighbour instances offered as its parts,
    :class:`affordgrasp.segmentation.tabletop.SegmenterConfig`): what the part view shows."""
    m = np.asarray(object_mask, bool).copy()
    for p in proposals:
        if p.kind == "attached":
            m |= p.mask
    return m


def part_tiles(rgb: np.ndarray, object_mask: np.ndarray, proposals: Sequence[np.ndarray],
               tile_px: int = 224, columns: int = 4) -> np.ndarray:
    """A grid of numbered tiles: the object's crop (its box grown by a quarter, at least 16 px),
    tile k with proposal k tinted and everything outside the object darkened."""
    from PIL import Image, ImageDraw, ImageFont
    from scipy import ndimage

    from ..segmentation.draw import PALETTE

    m = np.asarray(object_mask, bool)
    vs, us = np.nonzero(m)
    H, W = m.shape
    pad = max(16, int(0.25 * max(vs.max() - vs.min(), us.max() - us.min())))
    v0, v1 = max(0, vs.min() - pad), min(H, vs.max() + pad + 1)
    u0, u1 = max(0, us.min() - pad), min(W, us.max() + pad + 1)
    base = np.asarray(rgb, np.uint8)[v0:v1, u0:u1].astype(np.float32)
    base[~m[v0:v1, u0:u1]] *= 0.35
    n = len(proposals)
    cols = min(columns, n)
    rows = (n + cols - 1) // cols
    sheet = Image.new("RGB", (cols * tile_px, rows * tile_px), (255, 255, 255))
    font = ImageFont.load_default(size=22)
    scale = tile_px / max(v1 - v0, u1 - u0)
    size = (max(1, int((u1 - u0) * scale)), max(1, int((v1 - v0) * scale)))
    for k, p in enumerate(proposals):
        t = base.copy()
        pm = np.asarray(p, bool)[v0:v1, u0:u1]
        col = np.array(PALETTE[k % len(PALETTE)], np.float32)
        t[pm] = 0.45 * t[pm] + 0.55 * col
        tile = Image.fromarray(t.clip(0, 255).astype(np.uint8)).resize(size, Image.NEAREST)
        # the proposal's outline in white, two pixels wide at tile scale: a tint on a part of the same
        # hue (a green handle tinted green) would not show
        big = np.asarray(Image.fromarray(pm.astype(np.uint8) * 255).resize(size, Image.NEAREST)) > 0
        edge = big & ~ndimage.binary_erosion(big, iterations=2, border_value=0)
        arr = np.asarray(tile).copy()
        arr[edge] = 255
        tile = Image.fromarray(arr)
        x, y = (k % cols) * tile_px, (k // cols) * tile_px
        sheet.paste(tile, (x, y))
        d = ImageDraw.Draw(sheet)
        d.rectangle([x, y, x + tile_px - 1, y + tile_px - 1], outline=(0, 0, 0))
        d.rectangle([x + 2, y + 2, x + 34, y + 30], fill=(0, 0, 0))
        d.text((x + 6, y + 3), str(k + 1), fill=(255, 255, 255), font=font)
    return np.asarray(sheet)


# --------------------------------------------------------------------------
# pickers
# --------------------------------------------------------------------------

class VLMPicker:
    """Asks an OpenAI-compatible VLM (the ``openai`` reasoner's client and options) which mark."""

    name = "vlm"

    def __init__(self, cfg: MarksGrounderConfig) -> None:
        from ..reasoning.openai_vlm import OpenAIReasoner

        base = {f.name: getattr(cfg, f.name) for f in fields(OpenAIReasonerConfig)}
        base["examples_path"], base["few_shot"] = None, False  # the reasoner's own examples are not these
        self._reasoner = r = OpenAIReasoner(config=OpenAIReasonerConfig(**base))
        self._client, self._openai, self.model = r._client, r._openai, r.model
        self.where = r._where()
        box = cfg.mode == "box"
        self.examples = load_mark_examples(cfg.examples_path) if cfg.few_shot and not box else []
        if cfg.few_shot and box:
            from .marks_box import load_box_examples

            self.box_examples = load_box_examples(cfg.examples_path)
        else:
            self.box_examples = []
        from ..reasoning import prompts

        self.response_mode: str | None = prompts.RESPONSE_MODES[0] if cfg.json_schema else None
        self.cfg = cfg

    def build_request(self, step: str, image: np.ndarray, affordance: Affordance,
                      marks: Sequence[int]) -> dict[str, Any]:
        from ..reasoning.openai_vlm import encode_png_data_url

        rule = OBJECT_RULE if step == "object" else PART_RULE
        req: dict[str, Any] = {
            "model": self.model,
            "messages": [{"role": "system", "content": SYSTEM_PROMPT.format(step_rule=rule)},
                         *example_messages(self.examples, step),
                         {"role": "user", "content": [
                             {"type": "text", "text": question_text(step, affordance, marks)},
                             {"type": "image_url", "image_url": {"url": encode_png_data_url(image)}}]}],
            "temperature": float(self.cfg.temperature), "max_tokens": int(self.cfg.max_tokens)}
        if self.response_mode:
            req["response_format"] = response_format(marks, self.response_mode)
        return req

    def pick(self, step: str, image: np.ndarray, affordance: Affordance, marks: Sequence[int],
             record: dict[str, Any], **_: Any) -> int:
        """The mark the VLM names; every reply (or failure) appended to ``record["replies"]``.
        GroundingError when no valid answer came back within ``max_retries + 1`` attempts."""
        req = self.build_request(step, image, affordance, marks)

        def read(content: Any) -> tuple[int, dict[str, Any]]:
            mark, why = parse_mark_reply(content, marks)
            return mark, {"mark": mark, "reasoning": why}

        return self._ask(step, req, read, lambda mode: response_format(marks, mode), "mark", record)

    def build_box_request(self, step: str, image: np.ndarray, affordance: Affordance) -> dict[str, Any]:
        from ..reasoning.openai_vlm import encode_png_data_url
        from . import marks_box as mb

        H, W = np.asarray(image).shape[:2]
        rule = mb.BOX_OBJECT_RULE if step == "object" else mb.BOX_PART_RULE
        req: dict[str, Any] = {
            "model": self.model,
            "messages": [{"role": "system", "content": mb.BOX_SYSTEM_PROMPT.format(step_rule=rule, width=W,
                                                                                 height=H)},
                         *mb.box_example_messages(self.box_examples, step),
                         {"role": "user", "content": [
                             {"type": "text", "text": mb.box_question(step, affordance, W, H)},
                             {"type": "image_url", "image_url": {"url": encode_png_data_url(image)}}]}],
            "temperature": float(self.cfg.temperature), "max_tokens": int(self.cfg.max_tokens)}
        if self.response_mode:
            req["response_format"] = mb.box_response_format(self.response_mode)
        return req

    def ask_box(self, step: str, image: np.ndarray, affordance: Affordance, record: dict[str, Any],
                select: Callable[[Any], tuple[Any, dict[str, Any]]]) -> Any:
        """Ask for a box (and points) on ``image``; ``select(BoxReply)`` turns a valid box into the
        result and its record (raising ``BadBoxReply`` when it selects nothing: retried). Every reply
        (or failure) appended to ``record["replies"]``; GroundingError when none is valid in time."""
        from . import marks_box as mb

        H, W = np.asarray(image).shape[:2]
        req = self.build_box_request(step, image, affordance)

        def read(content: Any) -> tuple[Any, dict[str, Any]]:
            box = mb.parse_box_reply(content, W, H)
            out, rec = select(box)
            return out, {**box.as_record(), **rec}

        return self._ask(step, req, read, mb.box_response_format, "box", record)

    def _ask(self, step: str, req: dict[str, Any], read: Callable[[Any], tuple[Any, dict[str, Any]]],
             fmt: Callable[[str], dict[str, Any]], what: str, record: dict[str, Any]) -> Any:
        from ..reasoning.openai_vlm import _short, ask_with_retries
        from .marks_box import BadBoxReply

        replies = record.setdefault("replies", [])
        bad = (_BadReply, BadBoxReply)

        def next_format(why: str) -> None:
            modes = ("json_schema", "json_object")
            i = modes.index(req["response_format"]["type"]) + 1
            self.response_mode = modes[i] if i < len(modes) else None
            if self.response_mode:
                req["response_format"] = fmt(self.response_mode)
            else:
                req.pop("response_format")

        def parse(resp: Any) -> Any:
            content = None
            try:
                if isinstance(resp, (str, bytes)) or not getattr(resp, "choices", None):
                    raise _BadReply("the server's response is not a chat completion")
                msg = resp.choices[0].message
                if getattr(msg, "refusal", None):
                    raise _BadReply(f"the model refused: '{_short(msg.refusal)}'")
                content = msg.content
                out, rec = read(content)
            except bad as e:
                replies.append({"step": step, "content": content if isinstance(content, str) else None,
                                "error": str(e)})
                raise
            replies.append({"step": step, "content": content, **rec})
            return out

        return ask_with_retries(
            self._openai, self._client.chat.completions.create, req, attempts=int(self.cfg.max_retries) + 1,
            retry_base_delay_s=float(self.cfg.retry_base_delay_s), timeout_s=float(self.cfg.timeout_s),
            parse=parse, bad_reply=bad, next_format=next_format,
            fatal=lambda last: GroundingError(f"marks grounder ({self.where}): {last}"),
            exhausted=lambda n, last: GroundingError(f"marks grounder ({self.where}): no valid {step} {what} after "
                                                     f"{n} attempt(s); last: {last}"),
            on_failure=lambda last: replies.append({"step": step, "error": last}))


class OraclePicker:
    """Test double (simulation only): chooses the mark with the best IoU with the simulator's mask of
    the object (``step="object"``) or of its part (``"part"``), from the ``oracle`` grounder's
    context (``instance_mask``, ``part_masks``, ``labels``, optional ``target_instance``)."""

    name = "oracle"

    def pick(self, step: str, image: np.ndarray, affordance: Affordance, marks: Sequence[int],
             record: dict[str, Any], masks: Sequence[np.ndarray] = (), truth: np.ndarray | None = None,
             **_: Any) -> int:
        from ..segmentation.metrics import iou

        if truth is None or not np.asarray(truth).any():
            raise GroundingError(f"oracle picker: no ground-truth {step} mask to compare the marks with")
        scores = [iou(m, truth) for m in masks]
        best = int(np.argmax(scores))
        record.setdefault("replies", []).append({"step": step, "oracle": True, "mark": int(marks[best]),
                                                 "iou": round(float(scores[best]), 4)})
        return int(marks[best])


# --------------------------------------------------------------------------
# the grounder
# --------------------------------------------------------------------------

@dataclass(frozen=True)
class MarksGrounderConfig(OpenAIReasonerConfig):
    """Options of :class:`MarksGrounder`: the ``openai`` reasoner's (the VLM's endpoint and how it is
    asked: the same fields, defaults, docs and checks, inherited) plus the grounder's own; the two
    that mean something of their own here are declared again with their own docs."""

    #: send the strict json_schema response format (the marks shown as the enum of ``mark``); a server
    #: that rejects it by name gets "json_object" with the schema, then no format
    json_schema: bool = True
    #: JSON file of worked examples of the two questions (default None: the shipped
    #: ``data/marks_examples.json``)
    examples_path: str | None = None
    #: who picks the marks: "vlm" (the model at base_url) or "oracle" (a test double for the
    #: simulated benchmark: the best IoU with the simulator's masks; every record says so)
    picker: str = "vlm"
    #: most instances numbered on the image (the largest ones; count)
    max_marks: int = 20
    #: most part proposals shown for the chosen instance (1-16; the first is the whole instance)
    max_proposals: int = 12
    #: how the VLM answers: "marks" (it picks numbered marks) or "box" (for VLMs that localise
    #: natively, e.g. Qwen2.5-VL: it answers a box [x0, y0, x1, y1] and optional points on the plain
    #: image, then on the chosen instance's crop; the masks are the segments they select; its worked
    #: examples: ``data/marks_box_examples.json`` unless ``examples_path`` names a file of that form)
    mode: str = "marks"

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.picker not in PICKERS:
            raise ConfigError(f"picker must be one of {', '.join(PICKERS)}, got {self.picker!r}")
        if not 1 <= int(self.max_marks) <= 99:
            raise ConfigError(f"max_marks must be 1-99, got {self.max_marks}")
        if not 1 <= int(self.max_proposals) <= 16:
            raise ConfigError(f"max_proposals must be 1-16, got {self.max_proposals}")
        if self.mode not in MODES:
            raise ConfigError(f"mode must be one of {', '.join(MODES)}, got {self.mode!r}")
        if self.mode == "box" and self.picker != "vlm":
            raise ConfigError("mode 'box' asks a VLM for boxes: it takes picker 'vlm'")


class MarksGrounder:
    """Set-of-mark grounding over class-agnostic tabletop segments (options: :class:`MarksGrounderConfig`)."""

    name = "marks"
    config_class = MarksGrounderConfig

    def __init__(self, config: MarksGrounderConfig | None = None, **options: Any) -> None:
        self.config = cfg = configure(self, config, options)
        self.picker = OraclePicker() if cfg.picker == "oracle" else VLMPicker(cfg)

    def _truth(self, ctx: dict[str, Any], affordance: Affordance, step: str,
               chosen_gt: int | None = None) -> tuple[np.ndarray | None, int | None]:
        """The oracle picker's ground truth: the object's instance mask (the target's when it has the
        asked category, else the largest such), or that instance's mask of the asked part."""
        if self.config.picker != "oracle":
            return None, None
        missing = [k for k in ("instance_mask", "part_masks", "labels") if k not in ctx]
        if missing:
            raise InputError("marks grounder with the oracle picker needs the simulator's segmentation in its "
                             f"context (missing: {', '.join(missing)}); it works only in simulation")
        inst = np.asarray(ctx["instance_mask"])
        if step == "object":
            want = normalise_label(affordance.object)
            ids = [i for i, lab in ctx["labels"].items() if normalise_label(lab) == want and (inst == i).any()]
            if not ids:
                raise GroundingError(f"object {affordance.object!r} is not in view (oracle picker)")
            t = ctx.get("target_instance")
            gid = int(t) if t is not None and int(t) in ids else max(ids, key=lambda i: int((inst == i).sum()))
            return inst == gid, gid
        parts = {normalise_label(p): p for (i, p) in ctx["part_masks"] if int(i) == chosen_gt}
        name = parts.get(normalise_label(affordance.part))
        if name is None:
            raise PartGroundingError(f"the object has no part {affordance.part!r} (oracle picker); its parts: "
                                     f"{', '.join(sorted(parts.values())) or '(none)'}")
        return np.asarray(ctx["part_masks"][(chosen_gt, name)], bool), chosen_gt

    def ground(self, observation: Observation, affordance: Affordance,
               context: dict[str, Any] | None = None) -> Grounding:
        from ..segmentation.tabletop import segment_tabletop

        ctx = context or {}
        cfg = self.config
        obs = observation
        seg = segment_tabletop(obs.rgb, obs.depth_m, obs.intrinsics, obs.T_world_camera,
                               max_proposals=int(cfg.max_proposals))
        ids = seg.ids[: int(cfg.max_marks)]  # instances are numbered largest first
        picker = "oracle (ground-truth IoU; simulation only)" if cfg.picker == "oracle" else \
            f"vlm ({getattr(self.picker, 'model', '')})"
        record: dict[str, Any] = {"grounder": "marks", "picker": picker,
                                  "segment_ms": round(seg.timings_ms["total"], 2), "support": seg.support_source,
                                  "marks": [{"mark": d["id"], "pixels": d["pixels"], "box_xyxy": d["box_xyxy"],
                                             "height_m": d["height_m"]} for d in seg.describe() if d["id"] in ids]}
        if not ids:
            raise GroundingError("marks grounder: nothing found standing on the table")
        masks = [seg.mask(i) for i in ids]
        if cfg.mode == "box":
            return self._ground_box(obs, affordance, seg, ids, masks, record)
        truth, gid = self._truth(ctx, affordance, "object")
        image = object_image(obs.rgb, list(zip(ids, masks))) if cfg.picker == "vlm" else obs.rgb
        chosen = self.picker.pick("object", image, affordance, ids, record, masks=masks, truth=truth)
        record["object_mark"] = chosen
        obj_mask = seg.mask(chosen)
        props = seg.parts.get(chosen, [])[: int(cfg.max_proposals)]
        pmasks = [p.mask for p in props]
        record["part_marks"] = [{"mark": k + 1, "kind": p.kind, "axis": p.axis, "pixels": p.pixels}
                                for k, p in enumerate(props)]
        numbers = list(range(1, len(props) + 1))
        truth, _ = self._truth(ctx, affordance, "part", gid)
        image = part_tiles(obs.rgb, with_attached(obj_mask, props), pmasks) if cfg.picker == "vlm" else obs.rgb
        k = self.picker.pick("part", image, affordance, numbers, record, masks=pmasks, truth=truth)
        record["part_mark"] = k
        part_mask = pmasks[k - 1]
        if props[k - 1].kind == "attached":  # a neighbour taken as the part belongs to the object
            obj_mask = obj_mask | part_mask
        tag = "oracle picker" if cfg.picker == "oracle" else "vlm"
        return Grounding(
            object_box_xyxy=Grounding.box_from_mask(obj_mask), object_mask=obj_mask, part_mask=part_mask,
            scores={"object": 1.0, "part": 1.0, "object_pixels": float(obj_mask.sum()),
                    "part_pixels": float(part_mask.sum()), "marks": float(len(ids)),
                    "part_proposals": float(len(props))},
            object_label=f"{affordance.object} (marks: mark {chosen} of {len(ids)}, {tag})",
            part_label=f"{affordance.part} (marks: proposal {k} of {len(props)}, {props[k - 1].kind}, {tag})",
            info={"marks": record})

    def _ground_box(self, obs: Observation, affordance: Affordance, seg: Any, ids: list[int],
                    masks: list[np.ndarray], record: dict[str, Any]) -> Grounding:
        """Box mode: the object's box on the plain image selects an instance, the part's box on that
        instance's crop selects a part proposal (or the whole instance when none)."""
        from . import marks_box as mb

        cfg = self.config
        record["mode"] = "box"

        def select_object(reply: mb.BoxReply) -> tuple[int, dict[str, Any]]:
            chosen, scores = mb.select_instance(masks, ids, reply.box, reply.points)
            if chosen is None:
                raise mb.BadBoxReply(f"the box {[round(v, 1) for v in reply.box]} and its {len(reply.points)} "
                                     "point(s) select no segment on the table")
            return chosen, {"mark": chosen, "instances": scores}

        chosen = self.picker.ask_box("object", obs.rgb, affordance, record, select_object)
        last = record["replies"][-1]
        record.update(object_mark=chosen, object_box=last["box"], object_points=last["points"])
        obj_mask = seg.mask(chosen)
        props = seg.parts.get(chosen, [])[: int(cfg.max_proposals)]
        pmasks = [p.mask for p in props]
        record["part_marks"] = [{"mark": k + 1, "kind": p.kind, "axis": p.axis, "pixels": p.pixels}
                                for k, p in enumerate(props)]
        shown = with_attached(obj_mask, props)
        view = mb.part_view(shown)
        record["part_view"] = view.as_record()

        def select_part(reply: mb.BoxReply) -> tuple[int | None, dict[str, Any]]:
            (fx0, fy0), (fx1, fy1) = view.to_frame(*reply.box[:2]), view.to_frame(*reply.box[2:])
            pts = [view.to_frame(x, y) for x, y in reply.points]
            k, scores = mb.select_part(pmasks, shown, (fx0, fy0, fx1, fy1), pts)
            return k, {"mark": k, "box_frame": [round(v, 2) for v in (fx0, fy0, fx1, fy1)],
                       "proposals": scores}

        image = mb.part_view_image(obs.rgb, shown, view)
        k = self.picker.ask_box("part", image, affordance, record, select_part)
        last = record["replies"][-1]
        record.update(part_mark=k, part_box=last["box"], part_box_frame=last["box_frame"],
                      part_points=last["points"], part_fallback=k is None)
        part_mask = obj_mask if k is None else pmasks[k - 1]
        if k is not None and props[k - 1].kind == "attached":
            obj_mask = obj_mask | part_mask
        what = ("the whole instance: the part box selects no proposal" if k is None else
                f"proposal {k} of {len(props)}, {props[k - 1].kind}")
        return Grounding(
            object_box_xyxy=Grounding.box_from_mask(obj_mask), object_mask=obj_mask, part_mask=part_mask,
            scores={"object": 1.0, "part": 1.0 if k is not None else 0.5, "object_pixels": float(obj_mask.sum()),
                    "part_pixels": float(part_mask.sum()), "marks": float(len(ids)),
                    "part_proposals": float(len(props))},
            object_label=f"{affordance.object} (marks, box mode: instance {chosen} of {len(ids)}, vlm)",
            part_label=f"{affordance.part} (marks, box mode: {what}, vlm)",
            info={"marks": record})
