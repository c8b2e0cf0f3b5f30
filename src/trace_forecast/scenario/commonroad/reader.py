"""A small, safe reader for CommonRoad XML scenario files (versions 2018a, 2018b, 2020a).

Only what trace-forecast uses is read: lanelets (bounds, neighbours, speed limit, type), static and
dynamic obstacles (type, rectangle / circle / polygon shape, exact states) and planning problems
(initial state, goal region). The reader needs no optional package, and it refuses document type
declarations outright: no DTD, hence no entity expansion ("billion laughs") and no external entity
can be smuggled in through a hostile file. Every defect is one :class:`ScenarioError` naming the
file, the element and the fix.

States are ``[x m, y m, orientation rad, velocity m/s]`` at integer ``time`` steps of ``timeStepSize``.
"""

from __future__ import annotations

import math
import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ...errors import ScenarioError

SUPPORTED_VERSIONS = ("2018a", "2018b", "2020a")
_MAX_BYTES = 64 * 1024 * 1024  # refuse absurd inputs before parsing them [bytes]
_DTD = re.compile(rb"<!\s*(DOCTYPE|ENTITY)", re.IGNORECASE)


@dataclass(frozen=True)
class CRLanelet:
    """One lanelet: left / right bounds ``(P, 2)`` [m] in driving direction, and its neighbours."""

    id: int
    left: np.ndarray
    right: np.ndarray
    predecessors: tuple[int, ...] = ()
    successors: tuple[int, ...] = ()
    adj_left: tuple[int, bool] | None = None  # (id, same driving direction)
    adj_right: tuple[int, bool] | None = None
    speed_limit_mps: float | None = None
    types: tuple[str, ...] = ()

    @property
    def center(self) -> np.ndarray:
        """Centre line ``(P, 2)`` [m] (mean of the two bounds, point by point)."""
        return 0.5 * (self.left + self.right)

    @property
    def polygon_ring(self) -> np.ndarray:
        """Closed outline ``(2P, 2)`` [m]: left bound forward, right bound backward."""
        return np.vstack([self.left, self.right[::-1]])


@dataclass(frozen=True)
class CRShape:
    """An obstacle shape: ``rectangle`` (length, width [m]), ``circle`` (radius) or ``polygon``."""

    kind: str
    length_m: float = 0.0
    width_m: float = 0.0
    radius_m: float = 0.0
    center: tuple[float, float] = (0.0, 0.0)
    orientation_rad: float = 0.0
    vertices: np.ndarray | None = None


@dataclass(frozen=True)
class CRObstacle:
    """A static or dynamic obstacle; ``states`` ``(N, 4)`` at ``steps`` ``(N,)`` (initial first)."""

    id: int
    role: str  # static | dynamic
    type: str
    shape: CRShape
    steps: np.ndarray
    states: np.ndarray


@dataclass(frozen=True)
class CRPlanningProblem:
    """A planning problem: the ego's initial state and the centre of its goal region."""

    id: int
    initial: np.ndarray  # [x, y, orientation, velocity]
    initial_step: int
    goal_center: tuple[float, float] | None
    goal_step: tuple[int, int] | None  # time interval of the goal [steps]
    goal_lanelets: tuple[int, ...] = ()  # a goal given as lanelets instead of a shape


@dataclass(frozen=True)
class CRIncoming:
    """One incoming of an intersection (2020a): its lanelets and their successors by turn."""

    id: int
    lanelets: tuple[int, ...]
    successors_right: tuple[int, ...] = ()
    successors_straight: tuple[int, ...] = ()
    successors_left: tuple[int, ...] = ()


@dataclass(frozen=True)
class CRFile:
    """What was read from one file."""

    path: str
    version: str
    benchmark_id: str
    dt_s: float
    lanelets: tuple[CRLanelet, ...]
    obstacles: tuple[CRObstacle, ...]
    planning_problems: tuple[CRPlanningProblem, ...] = field(default=())
    # 2020a ``<intersection>`` elements (2018 files have none): one tuple of incomings each.
    intersections: tuple[tuple[CRIncoming, ...], ...] = field(default=())


class _Ctx:
    """Error context: the file and the element being read."""

    def __init__(self, path: str) -> None:
        self.path = path

    def fail(self, where: str, what: str) -> ScenarioError:
        return ScenarioError(self.path, where, what)

    def num(self, el: ET.Element | None, where: str) -> float:
        if el is None or el.text is None:
            raise self.fail(where, "missing number; the CommonRoad schema requires it here")
        try:
            v = float(el.text)
        except ValueError:
            raise self.fail(where, f"not a number: {el.text.strip()[:40]!r}") from None
        if not math.isfinite(v):
            raise self.fail(where, f"not a finite number: {el.text.strip()!r}")
        return v

    def value(self, el: ET.Element | None, where: str) -> float:
        """An ``<exact>`` value, or the middle of an ``<intervalStart>/<intervalEnd>`` pair."""
        if el is None:
            raise self.fail(where, "missing element; the CommonRoad schema requires it here")
        ex = el.find("exact")
        if ex is not None:
            return self.num(ex, where + ".exact")
        lo, hi = el.find("intervalStart"), el.find("intervalEnd")
        if lo is not None and hi is not None:
            return 0.5 * (
                self.num(lo, where + ".intervalStart") + self.num(hi, where + ".intervalEnd")
            )
        raise self.fail(where, "needs <exact> or <intervalStart>/<intervalEnd>")

    def point(self, el: ET.Element | None, where: str) -> tuple[float, float]:
        if el is None:
            raise self.fail(where, "missing point")
        return self.num(el.find("x"), where + ".x"), self.num(el.find("y"), where + ".y")

    def ref(self, el: ET.Element, where: str) -> int:
        try:
            return int(el.get("ref", ""))
        except ValueError:
            raise self.fail(where, f"ref must be an integer id, got {el.get('ref')!r}") from None


def parse_xml(path: str | Path) -> ET.Element:
    """The root element of a CommonRoad file, parsed safely (no DTD, bounded size)."""
    p = Path(path)
    name = str(p)
    try:
        size = p.stat().st_size
        if size > _MAX_BYTES:
            raise ScenarioError(
                name, "<file>", f"file is {size} bytes, above the {_MAX_BYTES} limit"
            )
        data = p.read_bytes()
    except OSError as e:
        raise ScenarioError(name, "<file>", f"cannot read the file: {e.strerror}") from e
    if _DTD.search(data):
        raise ScenarioError(
            name,
            "<!DOCTYPE>",
            "document type / entity declarations are not accepted (they can expand or fetch "
            "content); CommonRoad files have none: remove the declaration",
        )
    try:
        root = ET.fromstring(data)
    except ET.ParseError as e:
        line, col = getattr(e, "position", (0, 0))
        raise ScenarioError(
            name,
            f"line {line}, column {col + 1}",
            f"malformed XML ({e.msg if hasattr(e, 'msg') else e}); fix the file or re-export it "
            "from CommonRoad",
        ) from None
    if root.tag != "commonRoad":
        raise ScenarioError(
            name, "<root>", f"root element is <{root.tag}>, not <commonRoad>: not a CommonRoad file"
        )
    return root


def read_commonroad(path: str | Path) -> CRFile:
    """Read a CommonRoad XML file (2018a/b or 2020a) into plain arrays."""
    root = parse_xml(path)
    name = str(path)
    ctx = _Ctx(name)
    version = root.get("commonRoadVersion", "")
    if version not in SUPPORTED_VERSIONS:
        raise ScenarioError(
            name,
            "commonRoad@commonRoadVersion",
            f"unknown CommonRoad version {version!r}; supported: {', '.join(SUPPORTED_VERSIONS)} "
            "(convert newer files with commonroad-io's writer to 2020a)",
        )
    try:
        dt_s = float(root.get("timeStepSize", ""))
    except ValueError:
        raise ctx.fail("commonRoad@timeStepSize", "missing or not a number") from None
    if not (math.isfinite(dt_s) and dt_s > 0):
        raise ctx.fail("commonRoad@timeStepSize", f"must be a positive step [s], got {dt_s}")
    lanelets = tuple(_lanelet(ctx, el) for el in root.findall("lanelet"))
    if not lanelets:
        raise ctx.fail("lanelet", "the file has no lanelets, so no road to build the map from")
    obstacles: list[CRObstacle] = []
    for el in root.findall("obstacle"):  # 2018: one element with a <role>
        role = (el.findtext("role") or "").strip()
        if role not in ("static", "dynamic"):
            raise ctx.fail(
                f"obstacle[id={el.get('id')}].role", f"must be static or dynamic, got {role!r}"
            )
        obstacles.append(_obstacle(ctx, el, role))
    for tag, role in (("staticObstacle", "static"), ("dynamicObstacle", "dynamic")):
        obstacles.extend(_obstacle(ctx, el, role) for el in root.findall(tag))
    ids = [o.id for o in obstacles]
    dup = next((i for k, i in enumerate(ids) if i in ids[:k]), None)
    if dup is not None:
        raise ctx.fail(f"obstacle[id={dup}]", "two obstacles share this id; ids must be unique")
    problems = tuple(_planning_problem(ctx, el) for el in root.findall("planningProblem"))
    crossings = tuple(
        tuple(_incoming(ctx, inc) for inc in el.findall("incoming"))
        for el in root.findall("intersection")
    )
    return CRFile(
        path=name,
        version=version,
        benchmark_id=root.get("benchmarkID", Path(name).stem),
        dt_s=dt_s,
        lanelets=lanelets,
        obstacles=tuple(obstacles),
        planning_problems=problems,
        intersections=crossings,
    )


def _incoming(ctx: _Ctx, el: ET.Element) -> CRIncoming:
    iid = _int_id(ctx, el, "intersection.incoming")
    where = f"incoming[id={iid}]"

    def refs(tag: str) -> tuple[int, ...]:
        return tuple(ctx.ref(r, f"{where}.{tag}") for r in el.findall(tag))

    return CRIncoming(
        id=iid,
        lanelets=refs("incomingLanelet"),
        successors_right=refs("successorsRight"),
        successors_straight=refs("successorsStraight"),
        successors_left=refs("successorsLeft"),
    )


def _int_id(ctx: _Ctx, el: ET.Element, what: str) -> int:
    try:
        return int(el.get("id", ""))
    except ValueError:
        raise ctx.fail(f"{what}@id", f"must be an integer id, got {el.get('id')!r}") from None


def _bound(ctx: _Ctx, el: ET.Element | None, where: str) -> np.ndarray:
    if el is None:
        raise ctx.fail(where, "missing lanelet bound")
    pts = [ctx.point(p, f"{where}.point[{i}]") for i, p in enumerate(el.findall("point"))]
    if len(pts) < 2:
        raise ctx.fail(where, f"a bound needs at least 2 points, got {len(pts)}")
    return np.asarray(pts, dtype=float)


def _lanelet(ctx: _Ctx, el: ET.Element) -> CRLanelet:
    lid = _int_id(ctx, el, "lanelet")
    where = f"lanelet[id={lid}]"
    left = _bound(ctx, el.find("leftBound"), where + ".leftBound")
    right = _bound(ctx, el.find("rightBound"), where + ".rightBound")
    if len(left) != len(right):
        raise ctx.fail(
            where,
            f"leftBound has {len(left)} points and rightBound {len(right)}; CommonRoad requires "
            "the same number on both sides",
        )

    def adj(tag: str) -> tuple[int, bool] | None:
        a = el.find(tag)
        if a is None:
            return None
        d = a.get("drivingDir", "same")
        if d not in ("same", "opposite"):
            raise ctx.fail(f"{where}.{tag}@drivingDir", f"must be same or opposite, got {d!r}")
        return ctx.ref(a, f"{where}.{tag}"), d == "same"

    sl = el.find("speedLimit")
    return CRLanelet(
        id=lid,
        left=left,
        right=right,
        predecessors=tuple(ctx.ref(p, where + ".predecessor") for p in el.findall("predecessor")),
        successors=tuple(ctx.ref(p, where + ".successor") for p in el.findall("successor")),
        adj_left=adj("adjacentLeft"),
        adj_right=adj("adjacentRight"),
        speed_limit_mps=ctx.num(sl, where + ".speedLimit") if sl is not None else None,
        types=tuple((t.text or "").strip() for t in el.findall("laneletType")),
    )


def _shape(ctx: _Ctx, el: ET.Element | None, where: str) -> CRShape:
    if el is None or len(el) == 0:
        raise ctx.fail(where, "missing shape (rectangle, circle or polygon)")
    s = el[0]
    w = f"{where}.{s.tag}"
    orient = s.find("orientation")
    center = s.find("center")
    c = ctx.point(center, w + ".center") if center is not None else (0.0, 0.0)
    o = ctx.num(orient, w + ".orientation") if orient is not None else 0.0
    if s.tag == "rectangle":
        ln, wd = ctx.num(s.find("length"), w + ".length"), ctx.num(s.find("width"), w + ".width")
        if ln <= 0 or wd <= 0:
            raise ctx.fail(w, f"length and width must be positive, got {ln} x {wd} m")
        return CRShape("rectangle", length_m=ln, width_m=wd, center=c, orientation_rad=o)
    if s.tag == "circle":
        r = ctx.num(s.find("radius"), w + ".radius")
        if r <= 0:
            raise ctx.fail(w, f"radius must be positive, got {r} m")
        return CRShape("circle", radius_m=r, length_m=2 * r, width_m=2 * r, center=c)
    if s.tag == "polygon":
        v = np.asarray([ctx.point(p, f"{w}.point[{i}]") for i, p in enumerate(s.findall("point"))])
        if len(v) < 3:
            raise ctx.fail(w, "a polygon needs at least 3 points")
        ext = v.max(axis=0) - v.min(axis=0)
        return CRShape("polygon", length_m=float(ext[0]), width_m=float(ext[1]), vertices=v)
    raise ctx.fail(w, "unsupported shape; use rectangle, circle or polygon")


def _state(ctx: _Ctx, el: ET.Element, where: str) -> tuple[int, list[float]]:
    pos = el.find("position")
    if pos is None:
        raise ctx.fail(where + ".position", "missing position")
    pt = pos.find("point")
    if pt is not None:
        x, y = ctx.point(pt, where + ".position.point")
    else:  # an uncertain position: the centre of its shape
        shp = _shape(ctx, pos, where + ".position")
        if shp.vertices is not None:
            x, y = (float(a) for a in shp.vertices.mean(axis=0))
        else:
            x, y = shp.center
    t = ctx.value(el.find("time"), where + ".time")
    if abs(t - round(t)) > 1e-9 or t < 0:
        raise ctx.fail(where + ".time", f"time must be a whole step >= 0, got {t}")
    o = ctx.value(el.find("orientation"), where + ".orientation")
    vel = el.find("velocity")
    v = ctx.value(vel, where + ".velocity") if vel is not None else 0.0
    return round(t), [x, y, o, v]


def _obstacle(ctx: _Ctx, el: ET.Element, role: str) -> CRObstacle:
    oid = _int_id(ctx, el, "obstacle")
    where = f"obstacle[id={oid}]"
    otype = (el.findtext("type") or "unknown").strip()
    shape = _shape(ctx, el.find("shape"), where + ".shape")
    init = el.find("initialState")
    if init is None:
        raise ctx.fail(where + ".initialState", "missing initial state")
    rows = [_state(ctx, init, where + ".initialState")]
    traj = el.find("trajectory")
    if traj is not None:
        rows += [
            _state(ctx, s, f"{where}.trajectory.state[{i}]")
            for i, s in enumerate(traj.findall("state"))
        ]
    steps = np.array([r[0] for r in rows], dtype=np.int64)
    if np.any(np.diff(steps) != 1):
        k = int(np.argmax(np.diff(steps) != 1))
        raise ctx.fail(
            where + ".trajectory",
            f"states must be at consecutive time steps; step {steps[k]} is followed by {steps[k + 1]}",
        )
    return CRObstacle(
        id=oid,
        role=role,
        type=otype,
        shape=shape,
        steps=steps,
        states=np.asarray([r[1] for r in rows], dtype=float),
    )


def _planning_problem(ctx: _Ctx, el: ET.Element) -> CRPlanningProblem:
    pid = _int_id(ctx, el, "planningProblem")
    where = f"planningProblem[id={pid}]"
    init = el.find("initialState")
    if init is None:
        raise ctx.fail(where + ".initialState", "missing initial state")
    step, st = _state(ctx, init, where + ".initialState")
    goal = el.find("goalState")
    center = None
    gstep = None
    goal_lanelets: tuple[int, ...] = ()
    if goal is not None:
        gpos = goal.find("position")
        if gpos is not None and gpos.find("lanelet") is not None:
            goal_lanelets = tuple(
                ctx.ref(g, where + ".goalState.position.lanelet") for g in gpos.findall("lanelet")
            )
        elif gpos is not None and len(gpos):
            shp = _shape(ctx, gpos, where + ".goalState.position")
            center = (
                tuple(float(a) for a in shp.vertices.mean(axis=0))
                if shp.vertices is not None
                else shp.center
            )
        gt = goal.find("time")
        if gt is not None:
            lo, hi = gt.find("intervalStart"), gt.find("intervalEnd")
            if lo is not None and hi is not None:
                gstep = (
                    round(ctx.num(lo, where + ".goal.time")),
                    round(ctx.num(hi, where + ".goal.time")),
                )
            else:
                k = round(ctx.value(gt, where + ".goal.time"))
                gstep = (k, k)
    return CRPlanningProblem(
        id=pid,
        initial=np.asarray(st, dtype=float),
        initial_step=step,
        goal_center=center,
        goal_step=gstep,
        goal_lanelets=goal_lanelets,
    )
