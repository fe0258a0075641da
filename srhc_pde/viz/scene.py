"""The channels a Foxglove view of this package shows, and the messages on them (issue 30).

Every view (an MCAP file of a plan, a mission or a robot log, :mod:`srhc_pde.lab.mcaplog`; the
live server, :mod:`srhc_pde.live`) logs to one
:class:`SceneChannels`: the same topics with the same schemas, so a real run and its simulated
fan open side by side. Foxglove's well-known schemas (``foxglove.SceneUpdate``,
``foxglove.PoseInFrame``, ``foxglove.Grid``), encoded by the Foxglove SDK (``foxglove-sdk``, the
``viz`` extra) as protobuf; the command and the run outcome, for which no well-known schema
fits, as JSON with the schemas :data:`COMMAND_SCHEMA` and :data:`OUTCOME_SCHEMA`. One ``world``
frame; positions in metres (this package works in mm); headings as quaternions about z.

Topics (:data:`TOPICS`):

``/arena``
    SceneUpdate: the free space's boundary rings (walls and obstacles) as line loops.
``/plan``
    SceneUpdate: the reference path (line strip) and the waypoints (spheres).
``/legs``
    SceneUpdate: one entity ``leg_<i>`` a leg, its domain's boundary and its goal disc, with
    ``leg``, ``name`` and ``domain`` in its metadata.
``/fields/leg_<i>/theta_<deg>``
    Grid: g of leg i at the stored heading nearest the world heading ``deg`` (float32 field ``g``).
``/runs``
    SceneUpdate: every recorded run's path (blue: success, red: failure), ``run`` in the metadata.
``/robot/pose``
    PoseInFrame: the robot's pose at each control step.
``/robot/trail``
    SceneUpdate: the current run's path so far, one segment entity (``trail_<k>``) a step,
    cleared when a run starts.
``/robot/command``
    JSON ``srhc_pde.Command``: the command of each control step (name, gains, ω*, leg, run).
``/robot/outcome``
    JSON ``srhc_pde.Outcome``: success or failure at the end of a run.
``/events``
    JSON ``srhc_pde.Event``: a robot log's events and a ground station's records (new plans,
    invalidated legs, arena changes).
"""

from __future__ import annotations

import json
import math

import numpy as np

from ..core.errors import ArgumentError

__all__ = ["SceneChannels", "TOPICS", "COMMAND_SCHEMA", "OUTCOME_SCHEMA", "EVENT_SCHEMA", "foxglove_sdk",
           "field_topic", "layout_json", "command_record"]

MM = 1e-3  # metres per mm

_TIMESTAMP = {"type": "object", "description": "when (the message's log time)",
              "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}}}
COMMAND_SCHEMA = {
    "title": "srhc_pde.Command", "type": "object",
    "description": "The command of one control step of the stochastic receding horizon controller",
    "properties": {
        "timestamp": _TIMESTAMP,
        "run": {"type": "integer", "description": "run index (0 for a robot log)"},
        "leg": {"type": "integer", "description": "index of the leg flown"},
        "name": {"type": "string", "description": "command name from the robot profile, or Stop"},
        "left_gain": {"type": "integer"}, "right_gain": {"type": "integer"},
        "omega": {"type": ["number", "null"], "description": "requested turn rate ω* (rad/s); null when undefined"},
        "rate": {"type": ["number", "null"], "description": "the command's turn rate (rad/s); null when unknown"},
        "speed": {"type": ["number", "null"], "description": "the command's speed (m/s); null when unknown"},
        "reason": {"type": "string", "description": "why the command is Stop (empty otherwise)"},
    },
}
OUTCOME_SCHEMA = {
    "title": "srhc_pde.Outcome", "type": "object", "description": "How one run ended",
    "properties": {"timestamp": _TIMESTAMP, "run": {"type": "integer"}, "success": {"type": "boolean"},
                   "time_s": {"type": "number"}, "legs_done": {"type": "integer"}},
}
EVENT_SCHEMA = {
    "title": "srhc_pde.Event", "type": "object",
    "description": "A robot's log event or a ground station's record (plan, invalidate, change, ...)",
    "properties": {"timestamp": _TIMESTAMP, "source": {"type": "string", "description": "robot or station"},
                   "kind": {"type": "string"}, "detail": {"type": "object"}},
}
TOPICS = {
    "/arena": "foxglove.SceneUpdate", "/plan": "foxglove.SceneUpdate", "/legs": "foxglove.SceneUpdate",
    "/fields/leg_<i>/theta_<deg>": "foxglove.Grid", "/runs": "foxglove.SceneUpdate",
    "/robot/pose": "foxglove.PoseInFrame", "/robot/trail": "foxglove.SceneUpdate",
    "/robot/command": "srhc_pde.Command (JSON)", "/robot/outcome": "srhc_pde.Outcome (JSON)",
    "/events": "srhc_pde.Event (JSON)",
}


def foxglove_sdk():
    """The Foxglove SDK module, or an error that says how to install it."""
    try:
        import foxglove
    except ImportError:
        raise ArgumentError("Foxglove views (MCAP files, the live view) need the viz extra: "
                            "pip install 'srhc-pde[viz]'") from None
    return foxglove


def command_record(run: int, leg: int, name: str, gains, omega, rate=None, speed_mm_s=None, reason: str = "") -> dict:
    """A ``srhc_pde.Command`` record (:data:`COMMAND_SCHEMA`): ω* None where it is not finite,
    rate and speed None where unknown, the speed in m/s."""
    def number(v, scale=1.0):
        return None if v is None or not math.isfinite(float(v)) else float(v) * scale

    return {"run": int(run), "leg": int(leg), "name": str(name), "left_gain": int(gains[0]),
            "right_gain": int(gains[1]), "omega": number(omega), "rate": number(rate),
            "speed": number(speed_mm_s, MM), "reason": reason}


def field_topic(leg: int, deg: int) -> str:
    """The topic of leg ``leg``'s g at world heading ``deg``."""
    return f"/fields/leg_{leg:02d}/theta_{deg % 360:03d}"


def layout_json(n_legs: int, heading_deg: int = 0) -> str:
    """A Foxglove layout (JSON, built with the SDK's layout types) for these channels: the 3D scene
    (arena, plan, legs, runs, the robot, and every leg's g at ``heading_deg`` coloured 0 → 1),
    beside the timeline of commands and legs, ω* and the command's rate, and the run outcomes."""
    foxglove_sdk()
    import foxglove.layouts as L

    scene = {t: L.BaseRendererSceneUpdateTopicSettings(visible=True)
             for t in ("/arena", "/plan", "/legs", "/runs", "/robot/trail")}
    grids = {field_topic(i, heading_deg): L.BaseRendererGridTopicSettings(
        visible=True, color_mode="colormap", color_field="g", color_map="turbo", min_value=0.0, max_value=1.0,
        draw_behind=True) for i in range(n_legs)}
    pose = {"/robot/pose": L.BaseRendererPoseTopicSettings(visible=True)}
    three_d = L.ThreeDeePanel(title="scene", config=L.ThreeDeeConfig(follow_tf="world",
                                                                     topics={**grids, **scene, **pose}))
    side = L.SplitContainer(direction="column", items=[
        L.SplitItem(content=L.StateTransitionsPanel(title="command and leg", config=L.StateTransitionsConfig(paths=[
            L.StateTransitionsSeries(value="/robot/command.name", label="command"),
            L.StateTransitionsSeries(value="/robot/command.leg", label="leg")]))),
        L.SplitItem(content=L.PlotPanel(title="turn rate (rad/s)", config=L.PlotConfig(paths=[
            L.PlotSeries(value="/robot/command.omega", label="ω*"),
            L.PlotSeries(value="/robot/command.rate", label="command rate", line_interpolation="step")]))),
        L.SplitItem(content=L.RawMessagesPanel(title="outcome", config=L.RawMessagesConfig(topic_path="/robot/outcome"))),
    ])
    return L.Layout(content=L.SplitContainer(direction="row", items=[
        L.SplitItem(proportion=3, content=three_d), L.SplitItem(proportion=1, content=side)])).to_json()


_MESSAGES = None


def _msg():
    """``foxglove.messages``, imported once (the per-step helpers below are hot)."""
    global _MESSAGES
    if _MESSAGES is None:
        _MESSAGES = foxglove_sdk().messages
    return _MESSAGES


def _json_stamp(ns: int) -> dict:
    """A JSON message's own time stamp, as Foxglove reads one (``sec``, ``nsec``)."""
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def _stamp(ns: int):
    return _msg().Timestamp(ns // 1_000_000_000, ns % 1_000_000_000)


def _pose(x_mm: float, y_mm: float, theta: float):
    M = _msg()
    return M.Pose(position=M.Vector3(x=x_mm * MM, y=y_mm * MM, z=0.0),
                  orientation=M.Quaternion(x=0.0, y=0.0, z=math.sin(theta / 2), w=math.cos(theta / 2)))


def _color(rgba):
    return _msg().Color(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3])


def _line(xy_mm, rgba, loop=False, thickness=0.004):
    M = _msg()
    kind = M.LinePrimitiveLineType.LineLoop if loop else M.LinePrimitiveLineType.LineStrip
    pts = [M.Point3(x=x * MM, y=y * MM, z=0.0) for x, y in np.asarray(xy_mm, float).reshape(-1, 2).tolist()]
    return M.LinePrimitive(type=kind, thickness=thickness, scale_invariant=False, points=pts, color=_color(rgba))


def _entity(ns: int, id_: str, metadata: dict | None = None, **primitives):
    M = _msg()
    return M.SceneEntity(timestamp=_stamp(ns), frame_id="world", id=id_, frame_locked=False,
                         metadata=[M.KeyValuePair(key=k, value=str(v)) for k, v in (metadata or {}).items()],
                         **primitives)


def _circle(center, radius, n=48):
    t = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    return np.column_stack([center[0] + radius * np.cos(t), center[1] + radius * np.sin(t)])


def _rings(geom):
    """The boundary rings (mm) of a shapely (multi)polygon."""
    for poly in getattr(geom, "geoms", [geom]):
        yield np.asarray(poly.exterior.coords)[:-1]
        for ring in poly.interiors:
            yield np.asarray(ring.coords)[:-1]


class SceneChannels:
    """The view's channels in one Foxglove SDK context (an MCAP file's or a live server's).

    Times are nanoseconds since the Unix epoch; each ``log_*`` method stamps its messages and
    logs them at that time.
    """

    def __init__(self, context):
        fg = foxglove_sdk()
        from foxglove.channels import PoseInFrameChannel, SceneUpdateChannel

        self.context = context
        self._fg = fg
        self.arena = SceneUpdateChannel("/arena", context=context)
        self.plan = SceneUpdateChannel("/plan", context=context)
        self.legs = SceneUpdateChannel("/legs", context=context)
        self.runs = SceneUpdateChannel("/runs", context=context)
        self.pose = PoseInFrameChannel("/robot/pose", context=context)
        self.trail = SceneUpdateChannel("/robot/trail", context=context)
        self.command = self._json("/robot/command", COMMAND_SCHEMA)
        self.outcome = self._json("/robot/outcome", OUTCOME_SCHEMA)
        self.events = self._json("/events", EVENT_SCHEMA)
        self._fields: dict[str, object] = {}
        self._trail = None  # [run, segments so far, last point]

    def _json(self, topic: str, schema: dict):
        s = self._fg.Schema(name=schema["title"], encoding="jsonschema", data=json.dumps(schema).encode())
        return self._fg.Channel(topic, schema=s, message_encoding="json", context=self.context)

    def log_arena(self, free, ns: int, source: str = "") -> None:
        """The free space (a shapely (multi)polygon, mm): its boundary rings."""
        from foxglove.messages import SceneUpdate

        lines = [_line(ring, (0.1, 0.1, 0.1, 1.0), loop=True, thickness=0.006) for ring in _rings(free)]
        self.arena.log(SceneUpdate(entities=[_entity(ns, "arena", {"source": source}, lines=lines)]), log_time=ns)

    def log_plan(self, path_mm, waypoints_mm, ns: int) -> None:
        """The reference path and the waypoints (mm)."""
        from foxglove.messages import SceneUpdate, SpherePrimitive, Vector3

        spheres = [SpherePrimitive(pose=_pose(x, y, 0.0), size=Vector3(x=0.02, y=0.02, z=0.02),
                                   color=_color((0.85, 0.1, 0.1, 1.0))) for x, y in np.asarray(waypoints_mm)[:, :2]]
        ents = [_entity(ns, "path", lines=[_line(np.asarray(path_mm)[:, :2], (0.0, 0.0, 0.0, 0.8))]),
                _entity(ns, "waypoints", spheres=spheres)]
        self.plan.log(SceneUpdate(entities=ents), log_time=ns)

    def log_legs(self, legs, ns: int) -> None:
        """Every leg's domain boundary and goal disc, in the world (one entity a leg)."""
        from foxglove.messages import SceneUpdate

        ents = []
        for i, leg in enumerate(legs):
            dom = leg.field.domain
            hue = _palette(i)
            lines = [_line(leg.pose.points_to_world(np.asarray(loop)), hue, loop=True) for loop in dom.region.loops]
            goal = leg.pose.points_to_world(_circle(dom.goal.center, dom.goal.radius))
            lines.append(_line(goal, (0.85, 0.1, 0.1, 1.0), loop=True, thickness=0.003))
            ents.append(_entity(ns, f"leg_{i}", {"leg": i, "name": leg.name, "domain": dom.name,
                                                 "goal_radius_mm": dom.goal.radius}, lines=lines))
        self.legs.log(SceneUpdate(entities=ents), log_time=ns)

    def log_outlines(self, ns: int, outlines: dict, generation=None) -> None:
        """Legs given by their world outlines (a ground station's plan: leg id → ``{"rings": [[[x, y],
        ...], ...], "goal": [x, y, r]}``, mm), replacing every leg shown before."""
        from foxglove.messages import SceneEntityDeletion, SceneEntityDeletionType, SceneUpdate

        ents = []
        for i, (leg_id, shape) in enumerate(outlines.items()):
            lines = [_line(ring, _palette(i), loop=True) for ring in shape["rings"]]
            gx, gy, r = shape["goal"]
            lines.append(_line(_circle((gx, gy), r), (0.85, 0.1, 0.1, 1.0), loop=True, thickness=0.003))
            ents.append(_entity(ns, f"leg_{leg_id}", {"leg": i, "name": leg_id, "generation": generation,
                                                      "goal_radius_mm": r}, lines=lines))
        gone = SceneEntityDeletion(timestamp=_stamp(ns), type=SceneEntityDeletionType.All)
        self.legs.log(SceneUpdate(deletions=[gone], entities=ents), log_time=ns)

    def log_fields(self, legs, ns: int, headings_deg=(0, 90, 180, 270)) -> None:
        """g of every leg at the stored headings nearest the world headings ``headings_deg``."""
        from foxglove.channels import GridChannel
        from foxglove.messages import Grid, PackedElementField, PackedElementFieldNumericType, Vector2

        for i, leg in enumerate(legs):
            grid, g = leg.field.grid, leg.field.g
            # the grid's origin is the corner of its first cell: half a cell below the first node
            corner = leg.pose.points_to_world(np.array([[grid.x[0] - grid.h / 2, grid.y[0] - grid.h / 2]]))[0]
            for deg in headings_deg:
                k = int(round((math.radians(deg) - leg.pose.phi) / grid.dtheta)) % grid.n_theta
                topic = field_topic(i, deg)
                if topic not in self._fields:
                    self._fields[topic] = GridChannel(topic, context=self.context,
                                                      metadata={"leg": str(i), "heading_index": str(k)})
                data = np.ascontiguousarray(g[:, :, k].T, dtype="<f4")  # rows along y, x fastest
                msg = Grid(timestamp=_stamp(ns), frame_id="world", pose=_pose(corner[0], corner[1], leg.pose.phi),
                           column_count=grid.nx, cell_size=Vector2(x=grid.h * MM, y=grid.h * MM),
                           row_stride=4 * grid.nx, cell_stride=4,
                           fields=[PackedElementField(name="g", offset=0, type=PackedElementFieldNumericType.Float32)],
                           data=data.tobytes())
                self._fields[topic].log(msg, log_time=ns)

    def log_runs(self, runs, success, ns: int) -> None:
        """Every recorded run's path (blue: success, red: failure)."""
        from foxglove.messages import SceneUpdate

        ents = []
        for r, (run, ok) in enumerate(zip(runs, success)):
            m = np.isfinite(run["x"])
            xy = np.column_stack([run["x"][m], run["y"][m]])
            rgba = (0.12, 0.47, 0.71, 0.6) if ok else (0.84, 0.15, 0.16, 0.6)
            ents.append(_entity(ns, f"run_{r}", {"run": r, "success": bool(ok)}, lines=[_line(xy, rgba, thickness=0.002)]))
        self.runs.log(SceneUpdate(entities=ents), log_time=ns)

    def log_step(self, ns: int, x_mm: float | None, y_mm: float | None, theta: float | None, command: dict) -> None:
        """One control step: the pose, the trail's newest segment and the command (a dict of
        :data:`COMMAND_SCHEMA`'s fields; a run's first step clears the trail). A step without a
        pose (a robot's Stop when no valid pose came: ``x_mm`` None) logs the command alone."""
        M = _msg()
        if x_mm is not None:
            self.pose.log(M.PoseInFrame(timestamp=_stamp(ns), frame_id="world", pose=_pose(x_mm, y_mm, theta)),
                          log_time=ns)
            run = command.get("run", 0)
            if self._trail is None or self._trail[0] != run:  # a new run: a new trail
                gone = M.SceneEntityDeletion(timestamp=_stamp(ns), type=M.SceneEntityDeletionType.All)
                self.trail.log(M.SceneUpdate(deletions=[gone]), log_time=ns)
                self._trail = [run, 0, (x_mm, y_mm)]
            else:  # one segment a step (a whole trail a step would cost its length each time)
                _, k, last = self._trail
                ent = _entity(ns, f"trail_{k}", lines=[_line((last, (x_mm, y_mm)), (0.2, 0.6, 0.2, 1.0))])
                self.trail.log(M.SceneUpdate(entities=[ent]), log_time=ns)
                self._trail = [run, k + 1, (x_mm, y_mm)]
        self.command.log({**command, "timestamp": _json_stamp(ns)}, log_time=ns)

    def log_outcome(self, ns: int, run: int, success: bool, time_s: float, legs_done: int) -> None:
        """How run ``run`` ended."""
        self.outcome.log({"timestamp": _json_stamp(ns), "run": int(run), "success": bool(success),
                          "time_s": float(time_s),
                          "legs_done": int(legs_done)}, log_time=ns)


    def log_event(self, ns: int, source: str, kind: str, detail: dict) -> None:
        """A robot's or a station's event."""
        self.events.log({"timestamp": _json_stamp(ns), "source": source, "kind": kind,
                         "detail": json.loads(json.dumps(detail, default=str))},
                        log_time=ns)


def _palette(i: int):
    """A colour for leg i (matplotlib's tab10, without importing matplotlib)."""
    tab10 = ((0.12, 0.47, 0.71), (1.0, 0.5, 0.05), (0.17, 0.63, 0.17), (0.84, 0.15, 0.16), (0.58, 0.4, 0.74),
             (0.55, 0.34, 0.29), (0.89, 0.47, 0.76), (0.5, 0.5, 0.5), (0.74, 0.74, 0.13), (0.09, 0.75, 0.81))
    return (*tab10[i % 10], 0.9)
