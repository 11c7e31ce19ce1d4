"""Multi-action episodes (``--max-actions K``, docs/PROTOCOL.md section 10): clear the way, retry.

The one-shot protocol plans one grasp and stops. With ``K > 1`` physical actions:

- when the target's part has no feasible grasp (plan failure ``no_grasp`` / ``no_part``: nothing
  proposed, nothing collision-free, nothing reachable), the neighbour that blocks it most is chosen
  (:func:`choose_blocker`), grasped with the same pipeline as a whole object (no part constraint)
  and put down clear of the workspace (:func:`~affordgrasp.sim.actions.place_aside`); then the
  camera is rendered again and the target planned again;
- after a failed grasp of the target (slip, wrong part, wrong object, collision, unreachable), the
  robot puts down what it holds, re-observes and plans again with every failed grasp excluded
  (candidates within ``exclude_dist_m`` of its fingertip centre and ``exclude_angle_deg`` of its
  approach are not taken).

Success = the target lifted by its task part (the one-shot judge, unchanged) within K actions. The
first action is the one-shot episode's own (same render, same plan, same execution), so GSR@1 is
the paper's protocol. No removal is started in the last action slot (it could not lead to success).

Blocker choice: with the ``oracle`` grounder the neighbours are the renderer's instance masks (named
as simulator ground truth); with any other grounder each label in view is grounded with that
grounder and its object mask used (a grounder that cannot segment other objects gives no
neighbours: removal needs an instance segmentation). For the nearest neighbours, the target is
planned again with that neighbour's pixels taken out of the depth (its points no longer obstacles
for the hand, nor for the arm's reachability check); the neighbour whose removal alone gives the
most feasible grasps is chosen, ties (and the case where no single removal helps) broken by how many
of its observed points lie within the hand's reach of the target's part.
"""

from __future__ import annotations

import json
import time
from typing import Any

import numpy as np

from ..errors import AffordGraspError
from ..failures import Failure, of_error, recorded
from ..types import Grasps
from .clearing import (  # noqa: F401 - re-exported: the tests take them from here
    MultiConfig,
    _reach,
    blocker_scores,
    check_max_actions,
    choose_blocker,
    drop_excluded,
    excluding,
    near_excluded,
    neighbour_masks,
    plan_whole_object,
    rank_adjacent,
    rank_blockers,
    rank_hiders,
)
from .steps import candidate_labels


# --------------------------------------------------------------------------- the loop
def _grasp_doc(result, grasps: Grasps) -> dict:
    T_w = result.observation.T_world_camera @ grasps.poses[0]
    return {"T_world_grasp": np.round(T_w, 5).tolist(), "score": float(grasps.score[0]),
            "width_m": float(grasps.width_m[0])}


def _jsonable(d) -> Any:
    return json.loads(json.dumps(d, default=str))


class _Loop:
    """State of one multi-action run on a scene (see :func:`multi_action_loop`)."""

    def __init__(self, scene, pipe, instruction, max_actions, reasoner, oracle_grounding, exec_config,
                 on_frame, cfg):
        self.scene, self.pipe, self.instruction = scene, pipe, instruction
        self.K, self.reasoner, self.oracle = int(max_actions), reasoner, bool(oracle_grounding)
        self.exec_config, self.on_frame, self.cfg = exec_config, on_frame, cfg
        self.actions: list[dict] = []
        self.excluded: dict[Any, list[np.ndarray]] = {}
        self.slots: list[tuple[float, float]] = []  # where this robot put objects down
        self.entangled: str | None = None
        self.timings: dict[str, float] = {}
        self.out: dict[str, Any] = {"success": False, "failure": None, "stop": None}
        self.first_render = None  # the render of observation 0, when the caller made it
        self.render = None  # the latest render (its instance mask judges removals; the method never sees it)
        self.doubted: str | None = None  # why the target's detection of the last failed grasp was doubtful

    def t(self, stage: str, t0: float) -> float:
        ms = (time.perf_counter() - t0) * 1e3
        self.timings[stage] = self.timings.get(stage, 0.0) + ms
        return ms

    def observe(self, k: int):
        t0 = time.perf_counter()
        scene = self.scene
        rng = None
        if k > 0 and not scene.world.camera.sensor.ideal:  # a new frame, new sensor noise
            rng = np.random.default_rng([int(scene.seed), 1, k])
        if k == 0 and self.first_render is not None:
            render = self.first_render
        else:
            render = scene.render(rng)
        self.t("render", t0)
        self.render = render
        visible, _source = candidate_labels(self.pipe, render)
        ctx = render.oracle_context(scene.target.instance_id) if self.oracle else None
        return render.observation, visible, ctx

    def plan_target(self, obs, visible, ctx):
        reach = _reach(self.scene, self.pipe, obs, self.excluded.get("target", []), self.cfg)
        result = self.pipe.plan(obs, self.instruction, visible, grounding_context=ctx, reasoner=self.reasoner,
                                extra={"reachable": reach})
        for k, v in result.timings_ms.items():
            self.timings[k] = self.timings.get(k, 0.0) + v
        grasps = drop_excluded(result.grasps, obs.T_world_camera, self.excluded.get("target", []), self.cfg) \
            if result.ok else result.grasps
        return result, grasps

    def execute(self, obj, T_w, width):
        from ..sim.actions import execute_on

        t0 = time.perf_counter()
        outcome = execute_on(self.scene, obj, T_w, width, config=self.exec_config, on_frame=self.on_frame)
        return outcome, self.t("execute", t0)

    def lowered_retreat(self, outcome=None):
        """Leave the scene; after a lift, first put back down what the hand may still hold."""
        from ..sim.actions import retreat
        from ..sim.execution import ExecConfig

        t0 = time.perf_counter()
        phase = (outcome.details or {}).get("phase") if outcome is not None else None
        cfg = ExecConfig.named(self.exec_config) if isinstance(self.exec_config, str) else \
            (self.exec_config or ExecConfig())
        retreat(self.scene, lower_m=cfg.lift_m - 0.01 if phase in ("lift", "hold", "done") else 0.0)
        self.t("retreat", t0)

    def grasp_target(self, k, result, grasps, why) -> bool:
        """Action k: the target's best grasp. True when the episode is over (success)."""
        from ..sim.success import body_positions

        T_w = result.observation.T_world_camera @ grasps.poses[0]
        others = [o for o in self.scene.objects if o.body_id != self.scene.target.body_id]
        before = body_positions(self.scene.world.client, [o.body_id for o in others])
        outcome, ms = self.execute(self.scene.target, T_w, float(grasps.width_m[0]))
        after = body_positions(self.scene.world.client, [o.body_id for o in others])
        held = (outcome.details or {}).get("held_object")
        moved = sorted(((float(np.linalg.norm(after[o.body_id] - before[o.body_id])), o.category) for o in others),
                       reverse=True)
        act = {"index": k + 1, "kind": "grasp_target", "object": self.scene.target.category, "why": why,
               "plan": {"n_grasps": int(result.n_proposed), "n_ranked": int(len(grasps)),
                        "excluded": len(self.excluded.get("target", []))},
               "grasp": _grasp_doc(result, grasps), "success": bool(outcome.success),
               "failure": None if outcome.success else (outcome.failure or Failure.SLIPPED),
               "outcome": {k2: v for k2, v in outcome.to_dict().items() if k2 != "details"},
               "phase": (outcome.details or {}).get("phase"), "held_object": held,
               "timings_ms": {"execute": round(ms, 1)}}
        self.actions.append(act)
        self.out["last_target"] = {"grasp": act["grasp"], "outcome": outcome, "n_grasps": int(result.n_proposed)}
        if outcome.success:
            self.out.update(success=True, failure=None, stop="succeeded")
            return True
        self.out["failure"] = act["failure"]
        self.excluded.setdefault("target", []).append(T_w)
        self.doubted = self.doubtful(result)
        if self.doubted:
            act["doubtful"] = self.doubted
        if act["failure"] == "wrong_object" and held and held != self.scene.target.category and \
                self.put_aside_held(act, held, T_w, result.observation):
            return False
        if act["failure"] == "wrong_object":
            # what the hand held, or else what it moved most, instead of (or with) the target: the
            # robot sees it in its hand or displaced; it is moved aside before the next try
            if held and held != self.scene.target.category:
                self.entangled = held
            elif moved and moved[0][0] > 0.02:
                self.entangled = moved[0][1]
            act["entangled"] = self.entangled
        self.lowered_retreat(outcome)
        return False

    def put_aside_held(self, act, held: str, T_w, obs) -> bool:
        """The hand lifted a neighbour instead of the target: carry it aside now (the same action)."""
        from ..sim.actions import place_aside
        from ..sim.execution import observed_obstacles
        from ..sim.success import body_positions

        obj = next((o for o in self.scene.objects if o.category == held and o.body_id != self.scene.target.body_id
                    and body_positions(self.scene.world.client, [o.body_id])[o.body_id][2]
                    > self.scene.world.table_z + 0.08), None)
        if obj is None:
            return False
        t0 = time.perf_counter()
        act["place"] = place_aside(self.scene, obj, float(T_w[2, 3]), observed_obstacles(obs, self.scene.world.table_z),
                                   taken=self.slots)
        act["placed_object"] = held
        act["timings_ms"]["place"] = round(self.t("place", t0), 1)
        if "slot_xy" in act["place"]:
            self.slots.append(tuple(act["place"]["slot_xy"]))
        self.entangled = None
        self.lowered_retreat()
        return True

    def remove_blocker(self, k, obs, visible, ctx, result, only: str | None = None) -> bool:
        """Action k: move the neighbour that blocks the target most (``only``: the nearest object of
        that label). False when nothing can be removed."""
        t0 = time.perf_counter()
        ranked, source = choose_blocker(self.scene, self.pipe, obs, self.instruction, visible, result, ctx,
                                        self.reasoner, self.excluded.get("target", []), self.cfg, only=only)
        ms_choice = self.t("blocker", t0)
        summary = [{"object": c["object"], "enables_grasps": c["enables"], "near_points": c["near_points"],
                    "distance_m": round(c["distance_m"], 4)} for c in ranked]
        why = f"the last grasp of the target held the {only} too" if only else \
            f"the target's part has no feasible grasp ({result.failure}: {result.message})"
        if self._remove_first(k, obs, visible, ctx, ranked, {"source": source, "ranked": summary}, why, ms_choice):
            return True
        self.out["blocker"] = {"source": source, "ranked": summary,
                               "reason": "no neighbour blocks the part" if not ranked else
                               "no feasible grasp on any of the blocking neighbours"}
        return False

    def remove_hider(self, k, obs, visible, ctx, category: str, failure: str, message: str) -> bool:
        """Action k: the target (``category``) is not found in the frame: move the perceived object
        nearest where the grounder expects it (the largest one when it expects it nowhere) and look
        again. False when the grounder has no instance segmentation or nothing can be removed."""
        instances = getattr(self.pipe.grounder, "instances", None)
        expect = getattr(self.pipe.grounder, "expected_place", None)
        if not callable(instances) or not callable(expect):
            return False
        t0 = time.perf_counter()
        place = expect(obs, category)
        ranked = rank_hiders(instances(obs), place, self.cfg.hider_near_px)
        ms_choice = self.t("blocker", t0)
        doc = {"source": f"grounder {self.pipe.config.grounder} instance masks",
               "expected_place_px": None if place is None else [int(place[0]), int(place[1])],
               "ranked": [{"object": c["object"], "pixels": c["pixels"],
                           "distance_px": None if c["distance_px"] is None else round(c["distance_px"], 1)}
                          for c in ranked]}
        where = "nearest where it is expected" if place is not None else "largest in view (it is expected nowhere)"
        why = f"the {category} is not found ({failure}: {message}): move the object {where}, look again"
        if self._remove_first(k, obs, visible, ctx, ranked, doc, why, ms_choice):
            return True
        self.out["blocker"] = {**doc, "reason": "nothing in view near where the target is expected" if not ranked
                               else "no feasible grasp on any of the objects that may hide the target"}
        return False

    def doubtful(self, result) -> str | None:
        """Why the plan's detection of the target is doubtful (None when it is not, or when the
        grounder is not one whose confidence this loop reads: the learned one): its confidence
        below ``doubt_below``, or the object seen mostly as another category."""
        g = result.grounding
        if g is None or self.pipe.config.grounder != "learned" or self.cfg.doubt_below <= 0:
            return None
        conf = float((g.scores or {}).get("object", 1.0))
        if "seen mostly as" in (g.object_label or ""):
            return f"seen mostly as another category (confidence {conf:.2f})"
        if conf < self.cfg.doubt_below:
            return f"confidence {conf:.2f} below {self.cfg.doubt_below:.2f}"
        return None

    def remove_adjacent(self, k, obs, visible, ctx, result, doubt: str) -> bool:
        """Action k: a grasp of a doubtfully detected target failed: move the largest perceived
        object adjacent to the detection (within ``hider_near_px`` pixels of it) and look again."""
        instances = getattr(self.pipe.grounder, "instances", None)
        g = result.grounding
        if not callable(instances) or g is None:
            return False
        t0 = time.perf_counter()
        neigh, source = neighbour_masks(self.pipe, obs, visible, result.affordance, g.object_mask, ctx,
                                        self.cfg.own_piece_px)
        ranked = rank_adjacent(neigh, g.object_mask, self.cfg.hider_near_px)
        ms_choice = self.t("blocker", t0)
        doc = {"source": source, "doubt": doubt,
               "ranked": [{"object": c["object"], "pixels": c["pixels"], "distance_px": round(c["distance_px"], 1)}
                          for c in ranked]}
        why = f"the last grasp failed on a doubtful detection of the target ({doubt}): move the largest object " \
              f"next to it, look again"
        return self._remove_first(k, obs, visible, ctx, ranked, doc, why, ms_choice)

    def _remove_first(self, k, obs, visible, ctx, ranked, blocker_doc, why, ms_choice) -> bool:
        """Grasp and put aside the first of ``ranked`` (at most three tried) that has a feasible
        grasp; the action is recorded with ``blocker_doc`` and ``why``. False when none has."""
        from ..sim.actions import place_aside
        from ..sim.execution import observed_obstacles

        for c in ranked[:3]:
            key = ("neighbour", c["instance"] if c["instance"] is not None else c["object"])
            excl = self.excluded.get(key, [])
            reach = _reach(self.scene, self.pipe, obs, excl, self.cfg)
            t1 = time.perf_counter()
            try:
                plan = plan_whole_object(self.pipe, obs, self.instruction, visible, c["object"], c["mask"],
                                         {"reachable": reach})
            except AffordGraspError:
                continue
            self.t("plan_blocker", t1)
            grasps = drop_excluded(plan.grasps, obs.T_world_camera, excl, self.cfg) if plan.ok else plan.grasps
            if not plan.ok or not len(grasps):
                continue
            obj = self._scene_object(c, ctx)
            if obj is None:
                continue
            T_w = obs.T_world_camera @ grasps.poses[0]
            outcome, ms = self.execute(obj, T_w, float(grasps.width_m[0]))
            held = bool(outcome.lifted and outcome.both_fingers_contact and not outcome.others_disturbed)
            act = {"index": k + 1, "kind": "remove_blocker", "object": c["object"], "why": why,
                   "blocker": {**blocker_doc, "chosen": c["object"]},
                   "plan": {"n_grasps": int(plan.n_proposed), "excluded": len(excl)},
                   "grasp": _grasp_doc(plan, grasps), "held": held,
                   "outcome": {k2: v for k2, v in outcome.to_dict().items() if k2 != "details"},
                   "phase": (outcome.details or {}).get("phase"),
                   "timings_ms": {"choose": round(ms_choice, 1), "execute": round(ms, 1)}}
            if held:
                t2 = time.perf_counter()
                act["place"] = place_aside(self.scene, obj, float(T_w[2, 3]),
                                           observed_obstacles(obs, self.scene.world.table_z), taken=self.slots)
                if "slot_xy" in act["place"]:
                    self.slots.append(tuple(act["place"]["slot_xy"]))
                act["timings_ms"]["place"] = round(self.t("place", t2), 1)
                if not act["place"]["placed"]:
                    self.excluded.setdefault(key, []).append(T_w)
                self.lowered_retreat()
            else:
                self.excluded.setdefault(key, []).append(T_w)
                self.lowered_retreat(outcome)
            act["success"] = bool(held and act.get("place", {}).get("placed"))
            act["failure"] = None if act["success"] else (
                Failure.NOT_PLACED if held else (outcome.failure or Failure.SLIPPED))
            self.actions.append(_jsonable(act))
            return True
        return False

    def _asked(self, obs, visible) -> str | None:
        """The object the reasoner asks for in this frame (a plan that raised does not return it)."""
        try:
            return (self.reasoner or self.pipe.reasoner).reason(self.instruction, obs.rgb, visible).object
        except AffordGraspError:
            return None

    def _scene_object(self, c, ctx):
        """The simulator object behind a neighbour mask (to judge the removal; never given to the method)."""
        if c["instance"] is not None:
            return self.scene.object_by_instance(c["instance"])
        if ctx is None and self.render is None:
            return None
        judge = ctx["instance_mask"] if ctx is not None else self.render.instance_mask
        inst = np.asarray(judge)[c["mask"]]
        inst = inst[inst != 0]
        return self.scene.object_by_instance(int(np.bincount(inst).argmax())) if len(inst) else None

    def run(self) -> dict:
        for k in range(self.K):
            obs, visible, ctx = self.observe(k)
            try:
                result, grasps = self.plan_target(obs, visible, ctx)
            except AffordGraspError as e:
                msg = str(e)
                self.out.update(failure=recorded(of_error(e)),
                                error=msg, stop="plan error")
                if of_error(e) is Failure.NO_OBJECT and k < self.K - 1 and self.pipe.config.use_reasoner and \
                        callable(getattr(self.pipe.grounder, "expected_place", None)):
                    asked = self._asked(obs, visible)
                    if asked is not None and self.remove_hider(k, obs, visible, ctx, asked, "no_object", msg):
                        self.out["stop"] = None
                        continue
                break
            if k == 0:
                self.out["first_plan"] = result
            if result.ok and len(grasps):
                held, self.entangled = self.entangled, None
                if held and k < self.K - 1 and self.pipe.config.use_reasoner and \
                        self.remove_blocker(k, obs, visible, ctx, result, only=held):
                    continue
                doubt, self.doubted = self.doubted, None
                if doubt and k < self.K - 1 and self.doubtful(result) is not None and \
                        self.remove_adjacent(k, obs, visible, ctx, result, doubt):
                    continue
                last = self.actions[-1] if self.actions else None
                why = "first attempt" if last is None else (
                    f"after moving the {last['object']} aside" if last["kind"] == "remove_blocker" and last["success"]
                    else f"retry after {last['kind']} failed ({last['failure']})")
                if self.grasp_target(k, result, grasps, why):
                    break
                continue
            self.out["failure"] = recorded(result.failure or Failure.NO_GRASP)
            self.out["error"] = result.message if not result.ok else "every grasp is near a failed one"
            if self.out["failure"] == "no_object" and self.pipe.config.use_reasoner and k < self.K - 1 and \
                    result.affordance is not None and \
                    self.remove_hider(k, obs, visible, ctx, result.affordance.object, "no_object", result.message):
                continue
            if self.out["failure"] != "no_grasp" or not self.pipe.config.use_reasoner:
                self.out["stop"] = "no target to clear the way to"
                break
            if k == self.K - 1:
                self.out["stop"] = "no feasible grasp in the last action"
                break
            if not self.remove_blocker(k, obs, visible, ctx, result):
                self.out["stop"] = "no feasible grasp and nothing to remove"
                break
        else:
            self.out["stop"] = self.out["stop"] or "action budget spent"
        self.out["actions"] = self.actions
        self.out["timings_ms"] = self.timings
        return self.out


def multi_action_loop(scene, pipe, instruction: str, max_actions: int, *, reasoner=None,
                      oracle_grounding: bool = True, exec_config=None, on_frame=None,
                      config: MultiConfig | None = None, first_render=None) -> dict[str, Any]:
    """Run up to ``max_actions`` physical actions on ``scene`` with ``pipe`` for ``instruction``.

    ``reasoner``: an override (the oracle reasoner of an episode); ``oracle_grounding``: give the
    grounder the renderer's segmentation (the ``oracle`` grounder). Returns ``success``, ``failure``
    (the last target attempt's word), ``stop`` (why it ended), ``actions`` (one JSON-able dict per
    action: ``index``, ``kind`` = ``grasp_target`` | ``remove_blocker``, ``object``, ``why``,
    ``plan``, ``grasp``, ``outcome``, ``success``, ``failure``, ``timings_ms``; removals also
    ``blocker`` and ``place``), ``first_plan`` (the first PlanResult), ``last_target`` (the last
    target grasp and its Outcome), ``timings_ms`` (per stage, summed) and, when it stopped without
    a removal, ``blocker``. ``first_render``: the scene's render before any action, when the caller
    already has it (it is the first observation; the scene is not rendered twice).
    """
    k = check_max_actions(max_actions)
    loop = _Loop(scene, pipe, instruction, k, reasoner, oracle_grounding, exec_config, on_frame,
                 config or MultiConfig())
    loop.first_render = first_render
    return loop.run()


# --------------------------------------------------------------------------- the benchmark episode
def _first_action_failure(out: dict) -> str | None:
    """What the one-shot episode would have recorded: the first target grasp's word, or the first
    plan's failure when the first action was a removal or nothing was done."""
    acts = out.get("actions") or []
    if acts and acts[0]["kind"] == "grasp_target":
        return acts[0]["failure"]
    first = out.get("first_plan")
    if first is not None and not first.ok:
        return {"no_part": "no_grasp", "no_object": "no_object"}.get(first.failure, "no_grasp")
    return out.get("failure") or Failure.NO_GRASP


def multi_record(record: dict, out: dict, max_actions: int, method: str) -> dict:
    """Fill an episode record (``run_episode``'s fields) from a :func:`multi_action_loop` result:
    the top-level verdict is the episode's (within K actions), ``grasp`` / ``outcome`` /
    ``execution`` / ``held_object`` are the last target grasp's; added: ``max_actions``,
    ``n_actions``, ``success_at_1`` / ``failure_at_1`` (the first action alone: the one-shot
    protocol), ``stop`` and ``actions``."""
    first = out.get("first_plan")
    if first is not None:
        if first.affordance is not None:
            record["chosen_object"] = first.affordance.object
            record["chosen_part"] = first.affordance.part
            record["reasoning"] = first.affordance.reasoning[:300]
        record["n_grasps"] = first.n_proposed
    record["timings_ms"].update(out.get("timings_ms") or {})
    last = out.get("last_target")
    record["success"] = bool(out.get("success"))
    record["failure"] = None if record["success"] else (out.get("failure") or "no_grasp")
    if last is not None:
        oc = last["outcome"]
        record["lifted"], record["on_part"] = bool(oc.lifted), bool(oc.on_part)
        record["grasp"] = last["grasp"]
        record["outcome"] = {k: v for k, v in oc.to_dict().items() if k != "details"}
        if oc.details:
            record["execution"] = _jsonable(oc.details)
        held = (oc.details or {}).get("held_object")
        if held is not None:
            record["held_object"] = held
        if method == "graspnet":
            record["chosen_object"] = held
    if not record["success"] and out.get("error"):
        record["error"] = out["error"]
    acts = out.get("actions") or []
    record.update(max_actions=int(max_actions), n_actions=len(acts),
                  success_at_1=bool(acts and acts[0]["kind"] == "grasp_target" and acts[0]["success"]),
                  failure_at_1=None if acts and acts[0]["kind"] == "grasp_target" and acts[0]["success"]
                  else _first_action_failure(out),
                  stop=out.get("stop"), actions=acts)
    if out.get("blocker"):
        record["blocker"] = _jsonable({k: v for k, v in out["blocker"].items()})
    return record


def run_multi_episode(spec, max_actions: int) -> dict[str, Any]:
    """The benchmark episode of ``spec`` with up to ``max_actions`` physical actions (see
    :func:`affordgrasp.bench.episode.run_episode` for the one-shot episode and the record)."""
    import traceback

    from .steps import oracle_inputs, start_episode

    record, pipe, scene = start_episode(spec)
    cfg, method = pipe.config, spec.method
    try:
        render = scene.render()  # the first observation; its labels in view, as the one-shot record has them
        reasoner, _ = oracle_inputs(cfg, scene.target, render)
        visible, source = candidate_labels(pipe, render)
        if source == "perceived":  # (a simulator-labelled record keeps its earlier fields)
            record["candidates_simulator"] = render.labels_in_view()
            record["candidates_source"] = source
        record["candidates"] = visible
        out = multi_action_loop(scene, pipe, record["instruction"], max_actions, reasoner=reasoner,
                                oracle_grounding=cfg.use_reasoner and cfg.grounder == "oracle",
                                first_render=render)
        return multi_record(record, out, max_actions, method)
    except AffordGraspError as e:
        record.update(failure=Failure.ERROR, error=str(e), max_actions=int(max_actions))
        return record
    except Exception as e:  # noqa: BLE001 - a bug must not lose the benchmark: recorded, with its traceback tail
        record.update(failure=Failure.ERROR, error=f"{type(e).__name__}: {e}", max_actions=int(max_actions),
                      traceback=traceback.format_exc()[-2000:])
        return record
    finally:
        scene.world.close()
